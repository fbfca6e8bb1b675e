"""Where a cold start's compile goes: each of train.py's programs (init, prefill, the training
iteration, the deterministic evaluator) lowered and compiled alone, one after the other.

    python benchmarks/compile_cost.py                                   # gpu preset, 4 algorithms
    python benchmarks/compile_cost.py --algos improved_sac --set num_envs=256   # on a CPU
    python benchmarks/compile_cost.py --env-pieces --set num_envs=256   # inside the env step

train.py compiles the iteration (and the evaluator) on threads while init and prefill compile
and run, so its compile + prefill time is the longest chain, not the sum printed here; these
rows say which program that chain waits on. Run with `JAX_COMPILATION_CACHE_DIR=` (empty): a
persistent cache hit is not a compile.

`--env-pieces` compiles pieces of the env step alone instead, batched at the preset's
`num_envs` (the first algorithm's config): the auto-reset step the trainers take, the env step
without resets, the reset (and its layout sampling and kinematics), the physics substeps, one
`mjx.step` and its stages cumulatively (MJX's `fwd_position`, then velocity, actuation and
acceleration, then the constraint solver), collision detection alone and the lidar alone.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from common import compile_cache, hardware, overrides, train_args
from mujoco import mjx
from mujoco.mjx._src import forward as mjx_forward
from mujoco.mjx._src import solver as mjx_solver

import envs
from adasac_jax import layouts, programs, trainer
from envs.layout import sample_layout


def lower_and_compile(jitted, arguments) -> dict:
    """Seconds to lower, seconds to compile, lines of StableHLO of `jitted(*arguments)`."""
    tic = time.perf_counter()
    lowered = jitted.lower(*arguments)
    lower_s = time.perf_counter() - tic
    tic = time.perf_counter()
    lowered.compile()
    return {"lower s": lower_s, "compile s": time.perf_counter() - tic,
            "StableHLO lines": lowered.as_text().count("\n")}  # fmt: skip


def program_costs(algo: str, args) -> list[dict]:
    """One row per program: seconds to lower, seconds to compile, lines of StableHLO."""
    cfg = trainer.resolve(train_args(algo, 0, args))
    algo_fns, init, prefill, iterate = trainer.compiled_program(cfg)
    evaluator = programs.evaluator_program(  # train.py's final evaluation
        algo_fns.policy, trainer.scene_config(cfg), args.eval_episodes, True
    )
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(init, key)
    episode_keys = layouts.episode_keys("test", args.eval_episodes)
    jobs = [("init", init, (key,)), ("prefill", prefill, (state,)),
                ("train_iteration", iterate, (state,)),
                ("evaluator", evaluator, (state.policy_params, episode_keys))]  # fmt: skip
    return [{"program": name, **lower_and_compile(jitted, arguments)}
            for name, jitted, arguments in jobs]  # fmt: skip


def env_piece_costs(cfg: dict) -> list[dict]:
    """One row per piece of the env step, each jitted alone over the resolved config's batch of
    envs."""
    env = envs.NavEnv(trainer.scene_config(cfg), batch_size=cfg["num_envs"])
    wrapped, m, batch = envs.AutoReset(env), env.mjx_model, cfg["num_envs"]
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    state = jax.eval_shape(jax.vmap(wrapped.reset), keys)
    raw = jax.eval_shape(jax.vmap(env.reset), keys)
    action = jax.ShapeDtypeStruct((batch, env.action_size), jnp.float32)
    data, obstacle_xy = raw.pipeline_state, raw.info["obstacle_xy"]

    def mjx_stages(last: str):
        def stages(d):
            d = mjx_forward.fwd_position(m, d)
            if last != "fwd_position":
                d = mjx_forward.fwd_acceleration(
                    m, mjx_forward.fwd_actuation(m, mjx_forward.fwd_velocity(m, d))
                )
            return d if last != "solve" else mjx_solver.solve(m, d)

        return jax.vmap(stages)

    substeps = env.cfg.n_substeps
    pieces = [
        ("auto-reset step (step_batch)", wrapped.step_batch, (state, action)),
        ("env step (no reset)", jax.vmap(env.step), (raw, action)),
        ("reset (layout + kinematics + lidar)", jax.vmap(env.reset), (keys,)),
        ("reset's layout sampling", jax.vmap(lambda k: sample_layout(k, env.cfg)), (keys,)),
        ("reset's mjx.kinematics", jax.vmap(mjx.kinematics, (None, 0)), (m, data)),
        (f"physics: {substeps} x mjx.step", lambda d: jax.lax.fori_loop(
            0, substeps, lambda _, d: jax.vmap(mjx.step, (None, 0))(m, d), d), (data,)),
        ("physics: 1 x mjx.step", jax.vmap(mjx.step, (None, 0)), (m, data)),
        ("mjx.step's fwd_position (kinematics, inertia, collision, constraints)",
         mjx_stages("fwd_position"), (data,)),
        ("... + fwd_velocity, fwd_actuation, fwd_acceleration", mjx_stages("acceleration"),
         (data,)),
        ("... + the constraint solver", mjx_stages("solve"), (data,)),
        ("physics: 1 x mjx.collision", jax.vmap(mjx.collision, (None, 0)), (m, data)),
        (f"lidar: {env.cfg.num_lidar_beams} x mjx.ray", jax.vmap(env.lidar), (data, obstacle_xy)),
    ]  # fmt: skip
    return [{"program": name, **lower_and_compile(jax.jit(fn), arguments)}
            for name, fn, arguments in pieces]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["improved_sac", "sac", "ppo", "qlearning"])
    parser.add_argument("--preset", default="gpu")
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--eval-episodes", type=int, default=256)
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override preset values (e.g. num_envs=256)")  # fmt: skip
    parser.add_argument("--env-pieces", action="store_true",
                        help="compile pieces of the env step instead of the programs")  # fmt: skip
    args = parser.parse_args()
    args.set = overrides(args.set)
    print(hardware(
        f"scene {args.scene}", f"preset {args.preset}", f"{args.eval_episodes} evaluation episodes",
        compile_cache(), *(f"{k}={v}" for k, v in args.set.items()),
    ))  # fmt: skip
    if args.env_pieces:
        cfg = trainer.resolve(train_args(args.algos[0], 0, args))
        print(f"env pieces of {args.algos[0]}'s config, batched over {cfg['num_envs']:,} envs")
        print("| piece | lower s | compile s | StableHLO lines |\n|---|---|---|---|")
        for row in env_piece_costs(cfg):
            print(f"| {row['program']} | {row['lower s']:.1f} | {row['compile s']:.1f} "
                  f"| {row['StableHLO lines']:,} |", flush=True)  # fmt: skip
        return
    print("| algorithm | program | lower s | compile s | StableHLO lines |\n|---|---|---|---|---|")
    for algo in args.algos:
        rows = program_costs(algo, args)
        for row in rows:
            print(f"| {algo} | {row['program']} | {row['lower s']:.1f} | {row['compile s']:.1f} "
                  f"| {row['StableHLO lines']:,} |", flush=True)  # fmt: skip
        print(f"| {algo} | all four, one after the other | {sum(r['lower s'] for r in rows):.1f} "
              f"| {sum(r['compile s'] for r in rows):.1f} | |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
