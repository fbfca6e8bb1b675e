"""Env steps per second of a navigation scene vs batch size and lidar beams.

    python benchmarks/env_throughput.py                       # default scene, this device
    python benchmarks/env_throughput.py --batches 1024 16384 65536 --beams 24 64 360
    python benchmarks/env_throughput.py --obstacle-contacts off on  # the 0.4 change, same run
    python benchmarks/env_throughput.py --auto-reset ours every-env brax  # resets: finished envs,
                                                                          # every env, Brax's
    python benchmarks/env_throughput.py --solver 4/4 4/8  # solver / line-search iterations
    python benchmarks/env_throughput.py --physics jax warp  # MJX's back ends (warp: .[warp])

Random actions, auto-reset on, one jitted lax.scan of `--steps` batched steps per measurement
(compile excluded, timed over `--repeats` calls after one warm-up). `--auto-reset ours` is
`envs.AutoReset.step_batch`, what the trainers step: a new layout drawn for each finished env
only; `every-env` is `jax.vmap(envs.AutoReset.step)`, which draws one for every env each step
and keeps the finished envs' (the trainers' way before 0.9); `brax` steps the same env inside
Brax's training wrappers (an episode counter, and an auto-reset that returns each env to its
cached first state instead of drawing a new layout), as Brax's trainers do. `--solver` takes
ITERATIONS/LS_ITERATIONS pairs (SceneConfig.solver_iterations, solver_ls_iterations; the
default is the config's). Prints a Markdown table with the device named.
"""

import argparse
import itertools

import brax_reference
import jax
from brax.envs.wrappers import training as brax_wrappers
from common import hardware, time_calls
from substep_stability import default_solver, solver_pair

import envs


def measure(
    scene: str, batch: int, beams: int, steps: int, repeats: int, contacts: bool, auto_reset: str,
    solver: tuple[int, int], physics: str = "jax",
) -> tuple[float, float]:  # fmt: skip
    options = dict(
        num_lidar_beams=beams, obstacle_contacts=contacts, solver_iterations=solver[0],
        solver_ls_iterations=solver[1], physics_impl=physics,
    )  # fmt: skip
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    if auto_reset == "brax":  # batched inside (Brax's VmapWrapper)
        if physics != "jax":
            raise SystemExit("--auto-reset brax steps the jax back end only")
        raw = brax_reference.brax_env(scene, **options)
        env = brax_wrappers.wrap(raw, episode_length=raw.unwrapped.cfg.episode_length)
        reset, step = env.reset, env.step
    else:
        env = envs.AutoReset(envs.make(scene, batch_size=batch, **options))
        reset = jax.vmap(env.reset)
        step = env.step_batch if auto_reset == "ours" else jax.vmap(env.step)
    state = jax.jit(reset)(keys)

    @jax.jit
    def rollout(state, key):
        def body(state, key):
            action = jax.random.uniform(key, (batch, 2), minval=-1, maxval=1)
            return step(state, action), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    per_call_s, compile_s = time_calls(rollout, state, repeats)
    return batch * steps / per_call_s, compile_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    parser.add_argument("--beams", type=int, nargs="+", default=[24, 64, 360])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--obstacle-contacts", nargs="+", choices=["off", "on"], default=["off"],
                        help="simulate the chassis's contacts with walls and obstacles "
                        "(on: as before 0.4)")  # fmt: skip
    parser.add_argument("--auto-reset", nargs="+", choices=["ours", "every-env", "brax"],
                        default=["ours"],
                        help="ours: envs.AutoReset.step_batch (a new layout per episode, drawn "
                        "for the finished envs only); every-env: vmap of AutoReset.step (drawn "
                        "for every env, kept where one finished); brax: Brax's training "
                        "wrappers (back to each env's first state)")  # fmt: skip
    parser.add_argument("--solver", type=solver_pair, nargs="+", default=[default_solver()],
                        help="ITERATIONS/LS_ITERATIONS pairs")  # fmt: skip
    parser.add_argument("--physics", nargs="+", choices=["jax", "warp"], default=["jax"],
                        help="SceneConfig.physics_impl")  # fmt: skip
    args = parser.parse_args()
    print(hardware(f"scene {args.scene}"))
    print("| physics | auto-reset | obstacle contacts | solver | beams | batch | env steps/s | "
          "compile s |\n|" + "---|" * 8)  # fmt: skip
    settings = itertools.product(
        args.physics, args.auto_reset, args.obstacle_contacts, args.solver, args.beams,
        args.batches,
    )  # fmt: skip
    for physics, auto_reset, contacts, solver, beams, batch in settings:
        sps, compile_s = measure(
            args.scene, batch, beams, args.steps, args.repeats, contacts == "on", auto_reset,
            solver, physics,
        )  # fmt: skip
        print(f"| {physics} | {auto_reset} | {contacts} | {solver[0]}/{solver[1]} | {beams} | "
              f"{batch} | {sps:,.0f} | {compile_s:.1f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
