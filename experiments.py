"""Run the paper's Table 2 (algorithms) or Table 3 (ablation) over seeds, then tabulate.

python experiments.py table2 --preset paper --seeds 0-9   # Q-learning, PPO, SAC, improved SAC
python experiments.py table3 --preset paper --seeds 0-9   # SAC, +AR, +ALR, improved SAC, control
python experiments.py table2 --preset paper --seeds 0-9 --report-only   # tables from the runs

Every arm trains its seeds in one program (the seed a batch axis). Runs live in
runs/experiments/<preset>[_<scene>]/<arm>_s<seed> (shared by both tables, so SAC and improved
SAC train once); an interrupted command picks up where it stopped: finished runs are skipped,
unfinished ones resume from their last checkpoint. Every run is scored on the same held-out
test layouts (adasac_jax/layouts.py) of its scene and of the robustness scenes; periodic
evaluations use the validation layouts. Results go to results/<table>_<preset>[_<scene>]/:
table.md, runs.csv (one row per run), runs/<arm>_s<seed>/ (each run's config, final.json,
metrics.jsonl.gz and per-episode test data), curves.png, bars.png, meta.json.
"""

from __future__ import annotations

import dataclasses
import datetime
import gzip
import json
import pathlib
import shlex
import shutil
import sys
from typing import Literal

from adasac_jax import runtime

runtime.apply_defaults()  # the same JAX settings as train.py, before JAX starts

import tyro  # noqa: E402

from adasac_jax.checkpoint import CheckpointError  # noqa: E402
from adasac_jax.config import TrainArgs, parse_seeds, resolve  # noqa: E402
from adasac_jax.loop import Interrupted, train_group  # noqa: E402
from adasac_jax.metrics import ConvergenceRule  # noqa: E402
from adasac_jax.report import (  # noqa: E402
    build_table,
    claims,
    comparison_table,
    hardware,
    learning_rate_summary,
    load_run,
    mean_adaptive_weights,
    plot_bars,
    plot_curves,
    sensitivity_table,
    write_runs_csv,
)
from adasac_jax.run_dir import create_runs, source_commit  # noqa: E402
from adasac_jax.tables import ARMS, TABLES  # noqa: E402
from adasac_jax.trainer import open_resume  # noqa: E402

EVAL_EVERY = {"paper": 150, "cpu": 25, "gpu": 25, "smoke": 3}
"""Iterations between validation evaluations per preset (about ten per run)."""
RUN_FILES = ("config.json", "final.json", "test_episodes.json")
"""Files copied beside the table for each run (and metrics.jsonl, gzipped)."""


@dataclasses.dataclass
class ExperimentArgs:
    """Train every arm of a table over seeds and write the table with paired statistics."""

    table: tyro.conf.Positional[Literal["table2", "table3"]]
    """table2: Q-learning (paper's and our learning rate), PPO, SAC, improved SAC; table3: the
    ablation of SAC's two changes and the fixed-average-weights control."""
    preset: Literal["paper", "cpu", "gpu", "smoke"] = "paper"
    """Training preset of every run (paper: Table 1 of the paper)."""
    seeds: tuple[str, ...] = ("0-9",)
    """Seeds of every arm: a range 0-9 or a list 0 1 2 (use seeds never used to choose the
    preset; 10 or more for a claim)."""
    scene: str = "dynamic"
    arms: tuple[str, ...] | None = None
    """Only these arms of the table (default: all of them)."""
    eval_episodes: int = 500
    """Test episodes per run and scene (the paper uses 500)."""
    robustness_scenes: tuple[str, ...] = ("static", "dense")
    """Scenes every final policy is also tested on."""
    eval_every: int | None = None
    """Iterations between validation evaluations (default: EVAL_EVERY of the preset)."""
    validation_episodes: int = 100
    runs: str | None = None
    """Folder of the run directories (default: runs/experiments/<preset>[_<scene>])."""
    results: str = "results"
    """Parent folder of the table folders."""
    window: int = 100
    """Moving-average window (episodes) of the convergence rule (docs/metrics.md)."""
    band: float = 0.1
    """Band of the convergence rule (fixed before looking; 0.2 and 0.3 are a sensitivity row)."""
    report_only: bool = False
    """Do not train: tabulate the runs that are finished."""
    progress: bool = True


def run_dir_root(args: ExperimentArgs) -> pathlib.Path:
    if args.runs:
        return pathlib.Path(args.runs)
    suffix = "" if args.scene == "dynamic" else f"_{args.scene}"
    return pathlib.Path("runs") / "experiments" / f"{args.preset}{suffix}"


def ordered_arms(args: ExperimentArgs) -> list[str]:
    """The arms to train, improved SAC before the control that reads its weights."""
    arms = list(args.arms or TABLES[args.table])
    unknown = [a for a in arms if a not in TABLES[args.table]]
    if unknown:
        raise ValueError(f"{', '.join(unknown)} not in {args.table} "
                         f"({', '.join(TABLES[args.table])})")  # fmt: skip
    if "sac_fixed_avg" in arms and "improved_sac" in arms:
        arms.remove("improved_sac")
        arms.insert(arms.index("sac_fixed_avg"), "improved_sac")
    return arms


def arm_args(args: ExperimentArgs, arm: str, root: pathlib.Path, seeds: list[int]) -> TrainArgs:
    flags = dict(ARMS[arm].flags)
    if arm == "sac_fixed_avg":
        flags["reward_weights"] = mean_adaptive_weights(
            finished_dirs(root, "improved_sac", seeds, require_all=True)
        )
    return TrainArgs(
        algo=ARMS[arm].algo, scene=args.scene, preset=args.preset,
        eval_episodes=args.eval_episodes, robustness_scenes=tuple(args.robustness_scenes),
        eval_every=EVAL_EVERY[args.preset] if args.eval_every is None else args.eval_every,
        validation_episodes=args.validation_episodes, out=str(root), progress=args.progress,
        devices=1, **flags,
    )  # fmt: skip


def finished_dirs(root: pathlib.Path, arm: str, seeds: list[int], require_all: bool = False):
    dirs = [root / f"{arm}_s{seed}" for seed in seeds]
    done = [d for d in dirs if (d / "final.json").exists()]
    if require_all and len(done) < len(dirs):
        missing = ", ".join(d.name for d in dirs if d not in done)
        raise ValueError(f"sac_fixed_avg needs improved SAC's finished runs first ({missing})")
    return done


def train_arm(args: ExperimentArgs, arm: str, root: pathlib.Path, seeds: list[int]) -> None:
    """Trains the unfinished seeds of one arm in one program (resuming those begun)."""
    todo = [s for s in seeds if not any((root / f"{arm}_s{s}" / f).exists()
                                        for f in ("final.json", "diverged.json"))]  # fmt: skip
    if not todo:
        return
    base = arm_args(args, arm, root, seeds)
    cfg = resolve(base)
    runs, new = [], []
    for seed in todo:
        run = root / f"{arm}_s{seed}"
        if (run / "config.json").exists():
            runs.append((run, open_resume(run), True))
        else:
            new.append(({**cfg, "seed": seed}, run.name))
    if new:
        runs += create_runs(root, [c for c, _ in new], [name for _, name in new])
    runs.sort(key=lambda r: r[1]["seed"])
    print(f"== {arm}: seeds {', '.join(str(r[1]['seed']) for r in runs)} in one program",
          flush=True)  # fmt: skip
    for outcome in train_group(runs, progress=args.progress):
        if outcome.error:  # a failed run is a result: train_group wrote diverged.json
            print(f"warning: {arm} seed {outcome.seed} diverged: {outcome.error}",
                  file=sys.stderr)  # fmt: skip


def report(args: ExperimentArgs, arms: list[str], root: pathlib.Path, seeds: list[int]):
    rule = ConvergenceRule(window=args.window, band=args.band).validate()
    results, dirs, diverged = [], {}, {}
    for arm in TABLES[args.table]:
        if arm not in arms:
            continue
        for seed in seeds:
            run = root / f"{arm}_s{seed}"
            if (run / "diverged.json").exists():
                diverged[arm] = diverged.get(arm, 0) + 1
            if (run / "final.json").exists():
                results.append(load_run(arm, run, rule))
                dirs.setdefault(arm, []).append(run)
    if not results:
        raise ValueError(f"no finished runs of {', '.join(arms)} under {root}")
    suffix = "" if args.scene == "dynamic" else f"_{args.scene}"
    out = pathlib.Path(args.results) / f"{args.table}_{args.preset}{suffix}"
    out.mkdir(parents=True, exist_ok=True)
    for arm_dirs in dirs.values():  # per-run data beside the table
        for run in arm_dirs:
            target = out / "runs" / run.name
            if target.resolve() == run.resolve():  # tabulating the copies themselves
                continue
            target.mkdir(parents=True, exist_ok=True)
            for name in RUN_FILES:
                if (run / name).exists():
                    shutil.copyfile(run / name, target / name)
            metrics = (run / "metrics.jsonl").read_bytes()
            (target / "metrics.jsonl.gz").write_bytes(gzip.compress(metrics, mtime=0))
    finals = [json.loads((d / "final.json").read_text()) for ds in dirs.values() for d in ds]
    meta = {
        "command": "python " + shlex.join(sys.argv),
        "date": datetime.date.today().isoformat(),
        "hardware": hardware(),
        "report_commit": source_commit(),
        "run_commits": sorted({str(f.get("commit")) for f in finals}),
        "run_versions": sorted({str(f.get("version")) for f in finals}),
        "run_hardware": sorted({f.get("hardware", "not recorded") for f in finals}),
        "runs": str(root),
        "seeds": seeds,
        "convergence_rule": dataclasses.asdict(rule),
        "seeds_finished": {a: len(d) for a, d in dirs.items()},
        "seeds_diverged": diverged,
        "test_layouts": "adasac_jax/layouts.py test set, episodes 0..eval_episodes-1",
    }
    weights = ""
    if "sac_fixed_avg" in dirs:
        cfg = json.loads((dirs["sac_fixed_avg"][0] / "config.json").read_text())
        weights = f"sac_fixed_avg's fixed weights (w1, w2, w3): {tuple(cfg['reward_weights'])}."
    lr = learning_rate_summary({a: d for a, d in dirs.items() if a in ("sac_alr", "improved_sac")})
    text = "\n".join([
        f"# {args.table}: preset {args.preset}, scene {args.scene}",
        "",
        f"Command: `{meta['command']}`  ",
        f"Tabulated on: {meta['hardware']}, {meta['date']}  ",
        f"Runs trained at {', '.join(meta['run_commits'])} (version "
        f"{', '.join(meta['run_versions'])}) on: {'; '.join(meta['run_hardware'])}",
        "",
        f"Each run's final deterministic policy on the {args.eval_episodes} held-out test "
        f"layouts of {args.scene} (and of {', '.join(args.robustness_scenes) or 'no other'}"
        " scene), the same layouts for every run; validation: mean of each run's last "
        "periodic evaluations on the validation layouts. Mean over seeds [95% percentile-"
        "bootstrap interval over seeds; none below 5 seeds]. Convergence episodes by the rule "
        f"of docs/metrics.md (window {args.window}, band {args.band}) on the training "
        "success curve (the same for every reward weighting) and on the return curve, over "
        "the runs that converged. Per-run values: runs.csv.",
        "",
        build_table(args.table, results),
        "",
        comparison_table(args.table, results),
        *[f"- {a}: {n} run(s) diverged (NaN) and are left out of the table." for a, n in
          diverged.items()],
        weights,
        "",
        *claims(results),
        "",
        "Sensitivity of convergence episodes (training success) to the band:",
        "",
        sensitivity_table(dirs, window=args.window),
        "",
        *(["Adaptive learning rate: the multiplier eta_t / eta_0 over all iterations of all "
           "seeds, and the share of loss ratios clipped or unusable (forced to 1):", "", lr,
           ""] if lr else []),
    ])  # fmt: skip
    (out / "table.md").write_text(text)
    write_runs_csv(out / "runs.csv", results)
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    plot_curves(args.table, dirs, out / "curves.png", window=args.window)
    plot_bars(args.table, results, out / "bars.png")
    print(text)
    return out


def main() -> int:
    args = tyro.cli(ExperimentArgs)
    try:
        if args.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be positive, got {args.eval_episodes}")
        seeds = parse_seeds(args.seeds)
        arms = ordered_arms(args)
        import envs

        for scene in (args.scene, *args.robustness_scenes):
            envs.default_config(scene)
        root = run_dir_root(args)
        if not args.report_only:
            for arm in arms:
                train_arm(args, arm, root, seeds)
        report(args, arms, root, seeds)
    except Interrupted as err:
        print(f"{err} (or rerun this command: it resumes)", file=sys.stderr)
        return 130
    except (ValueError, CheckpointError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
