"""Run the paper's Table 2 (algorithms) or Table 3 (ablation) over seeds, then tabulate.

python experiments.py table2 --preset paper --seeds 5     # Q-learning, PPO, SAC, improved SAC
python experiments.py table3 --preset paper --seeds 5     # SAC, +AR, +ALR, improved SAC
python experiments.py table2 --preset paper --report-only  # tables from the finished runs

Runs live in runs/experiments/<preset>[_<scene>]/<algo>_s<seed> (shared by both tables, so SAC
and improved SAC train once) and run one after another; an interrupted command picks up where
it stopped: finished runs are skipped, unfinished ones resume from their last checkpoint.
Results go to results/<table>_<preset>[_<scene>]/: table.md, table.csv, curves.png, bars.png,
meta.json (command, hardware, date).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import pathlib
import shlex
import sys
from typing import Literal

import tyro

from adasac_jax.checkpoint import CheckpointError
from adasac_jax.metrics import ConvergenceRule
from adasac_jax.report import (
    TABLES,
    build_table,
    claims,
    hardware,
    load_run,
    plot_bars,
    plot_curves,
    write_csv,
)
from adasac_jax.trainer import TrainArgs, TrainingDiverged, train


@dataclasses.dataclass
class ExperimentArgs:
    """Train every algorithm of a table over seeds and write the table with intervals."""

    table: tyro.conf.Positional[Literal["table2", "table3"]]
    """table2: Q-learning, PPO, SAC, improved SAC; table3: the ablation of SAC's two changes."""
    preset: Literal["paper", "cpu", "gpu", "smoke"] = "paper"
    """Training preset of every run (paper: Table 1 of the paper)."""
    seeds: int = 5
    """Seeds per algorithm (0 .. seeds-1); 10 recommended."""
    scene: str = "dynamic"
    algos: tuple[str, ...] | None = None
    """Only these algorithms of the table (default: all of them)."""
    eval_episodes: int = 500
    """Test episodes per run (the paper uses 500)."""
    runs: str | None = None
    """Folder of the run directories (default: runs/experiments/<preset>[_<scene>])."""
    results: str = "results"
    """Parent folder of the table folders."""
    window: int = 100
    """Moving-average window (episodes) of the convergence rule (docs/metrics.md)."""
    band: float = 0.1
    """Band of the convergence rule, as a fraction of the moving average's range."""
    report_only: bool = False
    """Do not train: tabulate the runs that are finished."""
    progress: bool = True


def run_dir_root(args: ExperimentArgs) -> pathlib.Path:
    if args.runs:
        return pathlib.Path(args.runs)
    suffix = "" if args.scene == "dynamic" else f"_{args.scene}"
    return pathlib.Path("runs") / "experiments" / f"{args.preset}{suffix}"


def train_all(args: ExperimentArgs, algos, root: pathlib.Path) -> None:
    for seed in range(args.seeds):
        for algo in algos:
            run = root / f"{algo}_s{seed}"
            if (run / "final.json").exists() or (run / "diverged.json").exists():
                continue
            print(f"== {algo} seed {seed} -> {run}", flush=True)
            try:
                if (run / "config.json").exists():
                    train(TrainArgs(resume=str(run), progress=args.progress))
                else:
                    train(TrainArgs(
                        algo=algo, scene=args.scene, preset=args.preset, seed=seed,
                        eval_episodes=args.eval_episodes, out=str(root), name=run.name,
                        progress=args.progress,
                    ))  # fmt: skip
            except TrainingDiverged as err:  # a failed run is a result: record it, go on
                print(f"warning: {algo} seed {seed} diverged: {err}", file=sys.stderr)
                (run / "diverged.json").write_text(json.dumps({"error": str(err)}))


def report(args: ExperimentArgs, algos, root: pathlib.Path) -> pathlib.Path:
    rule = ConvergenceRule(window=args.window, band=args.band).validate()
    results, dirs, diverged = [], {}, {}
    for algo in algos:
        for seed in range(args.seeds):
            run = root / f"{algo}_s{seed}"
            if (run / "diverged.json").exists():
                diverged[algo] = diverged.get(algo, 0) + 1
            if (run / "final.json").exists():
                results.append(load_run(run, rule))
                dirs.setdefault(algo, []).append(run)
    if not results:
        raise ValueError(f"no finished runs of {', '.join(algos)} under {root}")
    suffix = "" if args.scene == "dynamic" else f"_{args.scene}"
    out = pathlib.Path(args.results) / f"{args.table}_{args.preset}{suffix}"
    out.mkdir(parents=True, exist_ok=True)
    table, rows = build_table(args.table, results)
    meta = {
        "command": "python " + shlex.join(sys.argv),
        "date": datetime.date.today().isoformat(),
        "hardware": hardware(),
        "runs": str(root),
        "convergence_rule": dataclasses.asdict(rule),
        "seeds_finished": {a: len(d) for a, d in dirs.items()},
        "seeds_diverged": diverged,
    }
    text = "\n".join([
        f"# {args.table}: preset {args.preset}, scene {args.scene}",
        "",
        f"Command: `{meta['command']}`  ",
        f"Hardware: {meta['hardware']}  ",
        f"Date: {meta['date']}",
        "",
        "Success: test success over each run's final deterministic policy "
        f"({args.eval_episodes} fresh layouts), mean over seeds with a 95% stratified-"
        "bootstrap interval; IQM over seeds; convergence episodes and average converged "
        f"reward by the rule of docs/metrics.md (window {args.window}, band {args.band}), over "
        "the runs that "
        "converged; P(improved SAC > this): probability of improvement in test success "
        "(rliable). The paper's single numbers are beside ours.",
        "",
        table,
        "",
        *[f"- {a}: {n} run(s) diverged (NaN) and are left out of the table." for a, n in
          diverged.items()],
        *claims(results),
        "",
    ])  # fmt: skip
    (out / "table.md").write_text(text)
    write_csv(out / "table.csv", rows)
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    plot_curves(args.table, dirs, out / "curves.png", window=args.window)
    plot_bars(rows, out / "bars.png")
    print(text)
    return out


def main() -> int:
    args = tyro.cli(ExperimentArgs)
    try:
        if args.seeds < 1:
            raise ValueError(f"seeds must be positive, got {args.seeds}")
        if args.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be positive, got {args.eval_episodes}")
        algos = args.algos or TABLES[args.table]
        unknown = [a for a in algos if a not in TABLES[args.table]]
        if unknown:
            raise ValueError(f"{', '.join(unknown)} not in {args.table} "
                             f"({', '.join(TABLES[args.table])})")  # fmt: skip
        import envs

        envs.default_config(args.scene)
        root = run_dir_root(args)
        if not args.report_only:
            train_all(args, algos, root)
        report(args, algos, root)
    except (ValueError, CheckpointError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
