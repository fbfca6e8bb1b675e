"""Stability test for the physics substep and the solver: the same episodes (same layouts, same
actions) at several `sim_dt` and solver iteration counts, compared with the finest of each.

    python benchmarks/substep_stability.py                       # 8 / 4 / 2 / 1 substeps
    python benchmarks/substep_stability.py --episodes 256 --sim-dts 0.0125 0.025 0.05
    python benchmarks/substep_stability.py --sim-dts 0.0125 0.025 --solver 8/16 4/8 2/4 1/2
    python benchmarks/substep_stability.py --sim-dts 0.025 --solver 8/16 4/8 4/4 4/3 4/2 3/8

Each episode runs without auto-reset for `--steps` control steps of smooth random commands
(a random walk in the action space, so the robot drives, turns and hits things); the table
gives, per `sim_dt`: the robot's position error against the reference (mean and max over
episodes and steps, while both runs are still in their episode), the share of episodes whose
outcome (success / collision / timeout) and end step match the reference, the largest
penetration depth seen (contact distance < 0), and env steps per second at this batch
(compile excluded). The first row is a baseline: the reference again, each robot started one
micrometre aside, which shows how far float rounding alone carries two runs apart (the wheels'
hops amplify it). A setting is safe when it changes neither outcomes nor trajectories beyond
what that baseline does and what the reward could notice (centimetres). `--solver` takes
ITERATIONS/LS_ITERATIONS pairs (SceneConfig.solver_iterations, solver_ls_iterations).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from common import hardware

import envs


def run(
    scene: str, sim_dt: float, solver: tuple[int, int], episodes: int, steps: int, seed: int,
    nudge: float = 0.0,
) -> dict:  # fmt: skip
    env = envs.make(
        scene, sim_dt=sim_dt, solver_iterations=solver[0], solver_ls_iterations=solver[1]
    )
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    root = env.ids.root_qpos

    @jax.jit
    def rollout(keys):
        state = jax.vmap(env.reset)(keys)
        data = state.pipeline_state
        data = data.replace(qpos=data.qpos.at[:, root].add(nudge))
        state = state.replace(pipeline_state=data)

        def body(carry, key):
            state, action, alive, end = carry
            action = jnp.clip(action + 0.3 * jax.random.normal(key, action.shape), -1, 1)
            nxt = jax.vmap(env.step)(state, action)
            xy = jax.vmap(lambda d: env.robot_pose(d)[0])(nxt.pipeline_state)
            depth = jnp.min(nxt.pipeline_state._impl.contact.dist, axis=-1, initial=0.0)
            end = jnp.where(alive & nxt.done, jnp.argmax(jnp.stack([
                nxt.metrics["success"], nxt.metrics["collision"], nxt.metrics["timeout"]
            ]), axis=0), end)  # fmt: skip
            out = (xy, alive, depth)
            return (nxt, action, alive & ~nxt.done, end), out

        action = jnp.zeros((episodes, 2))
        alive = jnp.ones(episodes, bool)
        end = jnp.full(episodes, -1)
        step_keys = jax.random.split(jax.random.PRNGKey(seed + 1), steps)
        (_, _, _, end), (xy, alive_before, depth) = jax.lax.scan(
            body, (state, action, alive, end), step_keys
        )
        return xy, alive_before, depth, end

    result = jax.block_until_ready(rollout(keys))
    tic = time.perf_counter()
    jax.block_until_ready(rollout(keys))
    sps = episodes * steps / (time.perf_counter() - tic)
    xy, alive, depth, end = (np.asarray(x) for x in result)
    return {"xy": xy, "alive": alive, "depth": depth, "end": end, "sps": sps}


def solver_pair(text: str) -> tuple[int, int]:
    iterations, ls_iterations = (int(x) for x in text.split("/"))
    return iterations, ls_iterations


def default_solver() -> tuple[int, int]:
    """The scene config's (solver_iterations, solver_ls_iterations)."""
    cfg = envs.SceneConfig()
    return cfg.solver_iterations, cfg.solver_ls_iterations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--sim-dts", type=float, nargs="+", default=[0.0125, 0.025, 0.05, 0.1])
    parser.add_argument("--solver", type=solver_pair, nargs="+", default=[default_solver()],
                        metavar="IT/LS", help="iterations / line-search iterations")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    reference = (min(args.sim_dts), max(args.solver))
    print(hardware(
        f"scene {args.scene}", f"{args.episodes} episodes x {args.steps} control steps of 0.1 s",
        f"reference sim_dt {reference[0]}", "solver {}/{}".format(*reference[1]),
    ))  # fmt: skip
    settings = [(dt, solver) for dt in sorted(args.sim_dts) for solver in args.solver]
    play = lambda dt, solver, nudge=0.0: run(  # noqa: E731
        args.scene, dt, solver, args.episodes, args.steps, args.seed, nudge
    )
    runs = {setting: play(*setting) for setting in settings}
    ref = runs[reference]
    rows = {"reference, started 1e-06 m aside (rounding baseline)": play(*reference, 1e-6)}
    rows.update({f"{dt} | {round(0.1 / dt)} | {it}/{ls}": r for (dt, (it, ls)), r in runs.items()})
    print("| sim_dt | substeps | solver | mean pos. error m | max pos. error m | same outcome | "
          "same end step | deepest penetration m | env steps/s |\n|" + "---|" * 9)  # fmt: skip
    for name, r in rows.items():
        both = ref["alive"] & r["alive"]
        err = np.linalg.norm(r["xy"] - ref["xy"], axis=-1)[both]
        same_outcome = np.mean(r["end"] == ref["end"])  # -1: still running at the end
        ref_len, len_ = ref["alive"].sum(0), r["alive"].sum(0)
        label = name if "|" in name else f"{name} | | "
        print(f"| {label} | {err.mean():.4f} | {err.max():.4f} | "
              f"{same_outcome:.1%} | {np.mean(ref_len == len_):.1%} | "
              f"{-min(0.0, r['depth'].min()):.4f} | {r['sps']:,.0f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
