"""Wall time of N seeds trained in one program (the seed a batch axis) against one seed alone.

python benchmarks/seed_batch.py --algo improved_sac --preset paper --num-seeds 1 10 \
    --total-env-steps 6000

Each seed count runs in a process of its own (a cold compile each, the persistent compile
cache off) and trains `--total-env-steps` per seed through train.py's own `train_group`. Prints
one JSON line per count: the compile + prefill time, the training loop's time, the final
evaluation's, and the speed-up of the loop over training the seeds one after another
(N x the one-seed loop time / the N-seed loop time).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent


def measure(args) -> dict:
    from common import hardware

    from adasac_jax import run_dir, trainer

    base = trainer.resolve(trainer.TrainArgs(
        algo=args.algo, scene=args.scene, preset=args.preset, total_env_steps=args.total_env_steps,
        eval_episodes=args.eval_episodes, devices=1, progress=False,
    ))  # fmt: skip
    base["total_episodes"] = None
    n = args.child
    with tempfile.TemporaryDirectory() as tmp:
        cfgs = [{**base, "seed": seed} for seed in range(n)]
        runs = run_dir.create_runs(tmp, cfgs, [f"s{seed}" for seed in range(n)])
        tic = time.perf_counter()
        outcomes = trainer.train_group(runs, progress=False)
        total = time.perf_counter() - tic
        rows = [
            json.loads(line) for line in (runs[0][0] / "metrics.jsonl").read_text().splitlines()
        ]
    summary = outcomes[0].summary
    loop = rows[-1]["wall_time"]  # from the first iteration's start to the last's end
    per_iteration = base["num_envs"] * base["steps_per_iteration"]
    prefilled = rows[0]["env_steps"] - per_iteration  # env steps before the loop
    return {
        "num_seeds": n,
        "algo": args.algo,
        "preset": args.preset,
        "env_steps_per_seed": summary["env_steps"],
        "iterations": summary["iterations"],
        "compile_and_prefill_s": round(total - summary["wall_time"], 2),
        "train_loop_s": round(loop, 2),
        "final_eval_s": round(summary["wall_time"] - loop, 2),
        "total_s": round(total, 2),
        "env_steps_per_s_all_seeds": round(n * (rows[-1]["env_steps"] - prefilled) / loop, 1),
        "hardware": hardware(),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", default="improved_sac")
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--num-seeds", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--total-env-steps", type=int, default=6000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(measure(args)), flush=True)
        return 0
    if any(n < 1 for n in args.num_seeds):
        raise SystemExit(f"--num-seeds must be positive, got {args.num_seeds}")
    results = []
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": ""}  # a cold compile in every process
    for n in args.num_seeds:
        cmd = [sys.executable, str(HERE / "seed_batch.py"), "--child", str(n), "--algo",
               args.algo, "--preset", args.preset, "--scene", args.scene, "--total-env-steps",
               str(args.total_env_steps), "--eval-episodes", str(args.eval_episodes)]  # fmt: skip
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            return out.returncode
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        one = next((r for r in results if r["num_seeds"] == 1), None)
        if one is not None:
            r = results[-1]
            r["loop_speedup_vs_sequential"] = round(
                r["num_seeds"] * one["train_loop_s"] / r["train_loop_s"], 2
            )
        print(json.dumps(results[-1]), flush=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    from adasac_jax import runtime

    runtime.apply_defaults()
    sys.exit(main())
