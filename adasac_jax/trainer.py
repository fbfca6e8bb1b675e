"""The training driver behind train.py: opens the runs a command asks for (new run
directories, or runs to resume with the changes a resume may make) and trains them as one
program. The names a notebook needs are importable from here too (listed in __all__)."""

from __future__ import annotations

import pathlib

from adasac_jax import parallel
from adasac_jax.checkpoint import CheckpointError
from adasac_jax.config import (
    RESUME_FLAGS,
    TrainArgs,
    check_available_devices,
    check_resume_flags,
    given_flags,
    not_applicable,
    parse_seeds,
    resolve,
    scene_config,
    validate,
)
from adasac_jax.loop import Interrupted, RunOutcome, TrainingDiverged, train_group
from adasac_jax.programs import compile_ahead, compiled_program, evaluate_policy
from adasac_jax.run_dir import create_runs, move_later_checkpoints_aside, read_config

__all__ = [
    "Interrupted",
    "RunOutcome",
    "TrainArgs",
    "TrainingDiverged",
    "compile_ahead",
    "compiled_program",
    "evaluate_policy",
    "open_resume",
    "open_runs",
    "read_config",
    "resolve",
    "scene_config",
    "train",
    "train_group",
    "train_runs",
]


def run_name(args: TrainArgs, cfg: dict, several: bool) -> str:
    """A new run's directory name: --name (with _s<seed> for one of several seeds), else
    <algo>_<scene>_s<seed>."""
    if args.name is None:
        return f"{cfg['algo']}_{cfg['scene']}_s{cfg['seed']}"
    return f"{args.name}_s{cfg['seed']}" if several else args.name


def open_resume(run_dir: str | pathlib.Path, args: TrainArgs | None = None,
                given: set[str] | None = None) -> dict:  # fmt: skip
    """The saved config of a run to continue, with the RESUME_FLAGS of `args` that were
    given (`given`, default: those differing from TrainArgs's defaults) applied."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise CheckpointError(f"no run to resume at {run_dir} (missing config.json)")
    cfg = read_config(run_dir)
    if args is not None:
        given = given_flags(args) if given is None else given
        check_resume_flags(given)
        for key in RESUME_FLAGS:
            if key not in given:
                continue
            if key not in cfg:
                raise not_applicable(key, cfg["algo"])
            cfg[key] = getattr(args, key)
        if args.devices is not None and args.devices != cfg["devices"]:
            raise ValueError(
                f"{run_dir} was trained on {cfg['devices']} device(s); resume it with "
                f"--devices {cfg['devices']}, not {args.devices}"
            )
    validate(cfg)
    check_available_devices(cfg)
    return cfg


def open_runs(args: TrainArgs, given: set[str] | None = None, one_run: bool = False) -> list:
    """[(run_dir, resolved config, resuming)] of the runs `args` asks for: the directories
    of --resume (with the flags in `given` applied, see open_resume), or new ones (one per
    seed of --seeds, else --seed). `one_run`: a ValueError, before any directory is made,
    if `args` asks for several (train() trains one)."""
    several = "train() {} one run; use train_runs() for several"
    if args.resume is not None:
        dirs = [args.resume] if isinstance(args.resume, str | pathlib.Path) else args.resume
        if not dirs:
            raise ValueError("--resume needs a run directory")
        if one_run and len(dirs) > 1:
            raise ValueError(several.format("resumes"))
        runs = [(pathlib.Path(d), open_resume(d, args, given), True) for d in dirs]
        if args.resume_from is not None:
            if len(runs) != 1:
                raise ValueError("--resume-from takes one run directory")
            move_later_checkpoints_aside(runs[0][0], args.resume_from)
        return runs
    if args.resume_from is not None:
        raise ValueError("--resume-from needs --resume RUN_DIR")
    base = resolve(args)
    if args.seeds is None:
        return create_runs(args.out, [base], [run_name(args, base, False)])
    if args.seed != 0:
        raise ValueError(f"--seed {args.seed} and --seeds both given; use --seeds alone")
    seeds = parse_seeds(args.seeds)
    if one_run and len(seeds) > 1:
        raise ValueError(several.format("trains"))
    cfgs = [{**base, "seed": seed} for seed in seeds]
    return create_runs(args.out, cfgs, [run_name(args, c, len(seeds) > 1) for c in cfgs])


def train(args: TrainArgs) -> dict:
    """Runs (or resumes) one seed's training and the final evaluation; returns the final
    summary. TrainingDiverged if a loss or parameter became non-finite."""
    (outcome,) = train_runs(args, one_run=True)
    if outcome.error is not None:
        raise TrainingDiverged(outcome.error)
    return outcome.summary


def train_runs(
    args: TrainArgs, given: set[str] | None = None, one_run: bool = False
) -> list[RunOutcome]:
    """Runs (or resumes) every run `args` asks for as one program (the seeds a batch axis);
    `given`: the flags set on the command line (given_flags), for a resume; `one_run`: see
    open_runs."""
    parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
    runs = open_runs(args, given, one_run)
    return train_group(runs, progress=args.progress, tensorboard=args.tensorboard)
