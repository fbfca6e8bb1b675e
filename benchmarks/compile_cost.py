"""Where a cold start's compile goes: each of train.py's programs (init, prefill, the training
iteration, the deterministic evaluator) lowered and compiled alone, one after the other.

    python benchmarks/compile_cost.py                                   # gpu preset, 4 algorithms
    python benchmarks/compile_cost.py --algos improved_sac --set num_envs=256   # on a CPU

train.py compiles the iteration (and the evaluator) on threads while init and prefill compile
and run, so its compile + prefill time is the longest chain, not the sum printed here; these
rows say which program that chain waits on. Run with `JAX_COMPILATION_CACHE_DIR=` (empty): a
persistent cache hit is not a compile.
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
from time_to_success import overrides, train_args

from adasac_jax import trainer


def program_costs(algo: str, args) -> list[dict]:
    """One row per program: seconds to lower, seconds to compile, lines of StableHLO."""
    cfg = trainer.resolve(train_args(algo, 0, args))
    algo_fns, init, prefill, iterate = trainer.compiled_program(cfg)
    evaluator = trainer._compiled_evaluator(  # train.py's final evaluation
        algo_fns.policy, trainer.scene_config(cfg), args.eval_episodes, True
    )
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(init, key)
    programs = [("init", init, (key,)), ("prefill", prefill, (state,)),
                ("train_iteration", iterate, (state,)),
                ("evaluator", evaluator, (state.policy_params, key))]  # fmt: skip
    rows = []
    for name, jitted, arguments in programs:
        tic = time.perf_counter()
        lowered = jitted.lower(*arguments)
        lower_s = time.perf_counter() - tic
        tic = time.perf_counter()
        lowered.compile()
        rows.append({
            "algorithm": algo, "program": name, "lower s": lower_s,
            "compile s": time.perf_counter() - tic,
            "StableHLO lines": lowered.as_text().count("\n"),
        })  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["improved_sac", "sac", "ppo", "qlearning"])
    parser.add_argument("--preset", default="gpu")
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--eval-episodes", type=int, default=256)
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override preset values (e.g. num_envs=256)")  # fmt: skip
    args = parser.parse_args()
    args.set = overrides(args.set)
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}, host: "
          f"{platform.processor() or platform.machine()}, jax {jax.__version__}, "
          f"scene {args.scene}, preset {args.preset}, {args.eval_episodes} evaluation episodes, "
          f"compile cache {jax.config.jax_compilation_cache_dir or 'off'}"
          + "".join(f", {k}={v}" for k, v in args.set.items()))  # fmt: skip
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
