"""Robustness of policies trained with and without the sim-to-real mix (docs/sim2real.md).

python benchmarks/sim2real_robustness.py --algo improved_sac --preset cpu --seeds 0-2 \
    --runs runs/robustness --episodes 500 --out results/sim2real_cpu

Trains `--algo` at `--preset` over `--seeds` twice, each time all seeds in one program: on the
clean scene (`train.py ... --out RUNS/clean`) and under the mix (`... --sim2real --out
RUNS/sim2real`); finished runs are kept, unfinished ones resumed. Then tests every final
policy on the same held-out test layouts, clean and under each perturbation of PERTURBATIONS
(one setting at a time, mostly stronger than the training mix, and the mix itself), and
writes robustness.csv (one row per run and test condition) and robustness.md to `--out`.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from adasac_jax import runtime  # noqa: E402

runtime.apply_defaults()

import adasac_jax  # noqa: E402
import envs  # noqa: E402
from adasac_jax import report, run_dir, trainer  # noqa: E402
from adasac_jax.algorithms import make_algorithm  # noqa: E402

PERTURBATIONS = {
    "clean": ("clean", {}),
    "noise": ("lidar noise 0.05 m", {"lidar_noise_std": 0.05}),
    "dropout": ("dropout 0.1", {"lidar_dropout": 0.1}),
    "offset": ("scan offset up to 0.1 rad", {"lidar_angle_offset": 0.1}),
    "latency": ("latency 2 steps", {"action_latency": 2}),
    "wheel_noise": ("wheel noise 0.1", {"wheel_noise_std": 0.1}),
    "slippery": ("friction x0.3-0.6", {"friction_range": (0.3, 0.6)}),
    "heavy": ("mass x1.5-2", {"mass_range": (1.5, 2.0)}),
    "mix": ("the training mix", dict(envs.SIM2REAL)),
}
"""Test conditions: name -> (column label, sim-to-real settings of envs.SIM2REAL_FIELDS)."""

CONDITIONS = {"clean": [], "sim2real": ["--sim2real"]}
"""Training conditions: name -> the train.py flags that make them."""


def seed_list(text: str) -> list[int]:
    if "-" in text:
        lo, hi = map(int, text.split("-"))
        return list(range(lo, hi + 1))
    return [int(s) for s in text.split(",")]


def train(args, condition: str, seeds: list[int]) -> list[pathlib.Path]:
    """The run directories of `condition`, trained (or resumed) until every one is final."""
    out = pathlib.Path(args.runs) / condition
    dirs = [out / f"{args.algo}_{args.scene}_s{seed}" for seed in seeds]
    if all((d / "final.json").exists() for d in dirs):
        return dirs
    if any(d.exists() for d in dirs):
        command = ["--resume", *map(str, dirs)]
    else:
        seed_args = ["--seeds", *map(str, seeds)]
        command = ["--algo", args.algo, "--preset", args.preset, "--scene", args.scene,
                   *seed_args, "--out", str(out), *CONDITIONS[condition]]  # fmt: skip
    command = [sys.executable, str(ROOT / "train.py"), *command, "--no-progress"]
    print("$", " ".join(command[1:]), flush=True)
    subprocess.run(command, check=True, cwd=ROOT)
    return dirs


def test_all(args, runs: dict[str, list[pathlib.Path]]) -> list[dict]:
    """One row per run and test condition: success, collision and timeout rates, return."""
    first = trainer.read_config(runs["clean"][0])
    clean = trainer.scene_config({**first, "scene_overrides": {}})
    # one policy function for every run (the same network), so that each test condition
    # compiles its evaluator once
    env = envs.AutoReset(envs.NavEnv(clean, batch_size=first["num_envs"]))
    algo = make_algorithm(first["algo"], first, env)
    params = {
        (condition, d): run_dir.load_policy_params(d, trainer.read_config(d), algo, None)
        for condition, dirs in runs.items()
        for d in dirs
    }
    rows = []
    for name in args.tests:
        settings = PERTURBATIONS[name][1]
        scene = envs.with_settings(clean, settings).validate()
        for (condition, run), p in params.items():
            result = trainer.evaluate_policy(algo.policy, p, scene, args.episodes)["eval"]
            rows.append({
                "trained": condition, "seed": trainer.read_config(run)["seed"], "test": name,
                "settings": json.dumps(settings),
                **{k: result[k]["value"] for k in
                   ("success_rate", "collision_rate", "timeout_rate", "return")},
            })  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    return rows


def markdown(rows: list[dict], args, runs) -> str:
    seeds = sorted({r["seed"] for r in rows})
    tests = args.tests
    head = "| trained | " + " | ".join(PERTURBATIONS[t][0] for t in tests) + " |"
    lines = [head, "|---" * (len(tests) + 1) + "|"]
    means = {}
    for condition in CONDITIONS:
        cells = []
        for test in tests:
            values = [r["success_rate"] for r in rows if r["trained"] == condition and
                      r["test"] == test]  # fmt: skip
            means[condition, test] = sum(values) / len(values)
            per_seed = " / ".join(f"{100 * v:.0f}" for v in values)
            cells.append(f"{100 * means[condition, test]:.1f} ({per_seed})")
        lines.append(f"| {condition} | " + " | ".join(cells) + " |")
    diffs = [f"{100 * (means['sim2real', t] - means['clean', t]):+.1f}" for t in tests]
    lines.append("| sim2real - clean | " + " | ".join(diffs) + " |")
    timings = {c: json.loads((dirs[0] / "final.json").read_text()).get("timings") or {}
               for c, dirs in runs.items()}  # fmt: skip
    return "\n".join([
        f"Test success (%) over {args.episodes} held-out test episodes per run, mean of seeds "
        f"{', '.join(map(str, seeds))} (each seed's value in brackets); {len(seeds)} seeds give "
        "no interval and no test. Columns: one sim-to-real setting at a time, then the "
        "training mix.",
        "",
        *lines,
        "",
        f"Command: `python benchmarks/sim2real_robustness.py --algo {args.algo} --preset "
        f"{args.preset} --scene {args.scene} --seeds {args.seeds} --runs {args.runs} "
        f"--episodes {args.episodes} --out {args.out}"
        + ("" if tests == list(PERTURBATIONS) else " --tests " + " ".join(tests))
        + "`",
        f"Date {datetime.date.today()}, {report.hardware()}, version "
        f"{adasac_jax.__version__}, commit {run_dir.source_commit()}.",
        "Training program, all seeds together (train.py's summary; s): " + "; ".join(
            f"{c}: {t['total_s']:.0f} in all, {t['training_s']:.0f} training"
            for c, t in timings.items() if "total_s" in t
        ) + ".",
        "",
    ])  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="improved_sac")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--seeds", default="0-2", help="a range (0-2) or a list (0,3,7)")
    parser.add_argument("--runs", default="runs/robustness")
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--out", default="results/sim2real_cpu")
    parser.add_argument("--tests", nargs="+", default=list(PERTURBATIONS),
                        choices=list(PERTURBATIONS), metavar="TEST",
                        help="default all: " + ", ".join(PERTURBATIONS))  # fmt: skip
    args = parser.parse_args()
    seeds = seed_list(args.seeds)
    runs = {condition: train(args, condition, seeds) for condition in CONDITIONS}
    rows = test_all(args, runs)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "robustness.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    text = markdown(rows, args, runs)
    (out / "robustness.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
