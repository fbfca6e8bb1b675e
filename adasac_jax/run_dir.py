"""A run directory's files: config.json (read, type-checked, migrated), policy.msgpack,
atomic writes, checkpoint housekeeping for a resume, and the source commit of a result."""

from __future__ import annotations

import functools
import json
import os
import pathlib
import sys

import flax.serialization
import jax
import numpy as np

from adasac_jax import parallel
from adasac_jax.algorithms import PRESETS, family, preset_values
from adasac_jax.checkpoint import Checkpointer, CheckpointError, WriteError, describe
from adasac_jax.config import DISCRETE_FIELDS, reward_weighting


def strict(value):
    """`value` with every non-finite float replaced by None, for strict JSON (null)."""
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def json_text(value, indent: int | None = None) -> str:
    """Strict JSON (NaN and Inf written as null): every file train.py writes parses with
    `json.loads(..., parse_constant=...)` refusing NaN."""
    return json.dumps(strict(value), indent=indent, allow_nan=False)


def read_config(run_dir: str | pathlib.Path) -> dict:
    """A run's saved config.json; CheckpointError if it is missing or corrupt."""
    path = pathlib.Path(run_dir) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{run_dir} is not a run directory (missing config.json)")
    try:
        cfg = json.loads(path.read_text())
        for key in ("algo", "scene", "preset"):  # what the other checks look up
            if not isinstance(cfg.get(key), str):
                raise CheckpointError(f"{path}: setting {key!r} must be a name, got "
                                      f"{cfg.get(key)!r}")  # fmt: skip
        family(cfg["algo"])
        cfg["hidden"] = tuple(cfg["hidden"])
        migrate_config(cfg)
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is corrupt ({err})") from err
    except KeyError as err:
        raise CheckpointError(f"{path} lacks the setting {err.args[0]!r}") from err
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path} is corrupt ({type(err).__name__}: {err})") from err
    check_saved_types(cfg, path)
    return cfg


def check_saved_types(cfg: dict, path: pathlib.Path) -> None:
    """A CheckpointError naming the setting if a saved config lacks one its algorithm's preset
    has, or holds a value of another type (a string where a number belongs, say)."""
    if cfg["preset"] not in PRESETS:
        raise CheckpointError(f"{path}: unknown preset {cfg['preset']!r}")
    reference = {**preset_values(cfg["preset"], cfg["algo"]), **RUN_SETTINGS}
    for key, example in reference.items():
        if key not in cfg:
            raise CheckpointError(f"{path} lacks the setting {key!r}")
        value = cfg[key]
        if value is None and (example is None or key in ("total_episodes", "total_env_steps")):
            continue
        if not _same_kind(value, example):
            raise CheckpointError(f"{path}: setting {key!r} has the wrong type: {value!r} "
                                  f"(expected {_kind_name(example)})")  # fmt: skip


RUN_SETTINGS = dict(seed=0, normalize_obs=True, obstacle_contacts=False, eval_episodes=1,
                    eval_every=0, validation_episodes=1, validation_last=1,
                    robustness_scenes=(), stochastic_eval=False, checkpoint_every=1,
                    checkpoint_buffer=True, keep_checkpoints=1, devices=1,
                    discrete_linear=(0.0,), discrete_angular=(0.0,),
                    reward_weighting="fixed", reward_weights=None,
                    scene_overrides={})  # fmt: skip
"""Every saved setting beside the preset's, with an example of its type (None: any)."""


def _same_kind(value, example) -> bool:
    if example is None:  # an optional number or tuple (reward_weights, a budget)
        return isinstance(value, int | float | tuple | list) and not isinstance(value, bool)
    if isinstance(example, bool):
        return isinstance(value, bool)
    if isinstance(example, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(example, float):
        return isinstance(value, int | float) and not isinstance(value, bool)
    if isinstance(example, tuple | list):
        return isinstance(value, tuple | list)
    return isinstance(value, type(example))


def _kind_name(example) -> str:
    if isinstance(example, bool):
        return "true or false"
    if isinstance(example, int):
        return "an integer"
    if isinstance(example, float):
        return "a number"
    if isinstance(example, tuple | list):
        return "a list"
    return "a string" if isinstance(example, str) else type(example).__name__


def migrate_config(cfg: dict) -> dict:
    """Fills the settings a run directory written before they existed lacks, with the values
    those runs used (in place; returns `cfg`): one device, obstacle contacts simulated, one
    lidar scan, 3 x 5 discrete actions, the scene's reward weights, no validation."""
    cfg.setdefault("devices", 1)
    cfg.setdefault("obstacle_contacts", True)
    cfg.setdefault("lidar_frames", 1)
    cfg.setdefault("discrete_linear", (0.0, 0.5, 1.0))
    cfg.setdefault("discrete_angular", (-1.0, -0.5, 0.0, 0.5, 1.0))
    for key in DISCRETE_FIELDS:
        cfg[key] = tuple(cfg[key])
    cfg.setdefault("reward_weighting", reward_weighting(cfg["algo"]))
    cfg.setdefault("reward_weights", None)
    if cfg["reward_weights"] is not None:
        cfg["reward_weights"] = tuple(cfg["reward_weights"])
    cfg.setdefault("eval_every", 0)
    cfg.setdefault("scene_overrides", {})
    cfg.setdefault("physics_impl", "jax")
    cfg.setdefault("keep_checkpoints", 3)
    cfg.setdefault("validation_episodes", 100)
    cfg.setdefault("validation_last", 3)
    cfg["robustness_scenes"] = tuple(cfg.get("robustness_scenes", ()))
    cfg.setdefault("stochastic_eval", family(cfg["algo"]) == "ppo")
    if family(cfg["algo"]) == "sac":
        cfg.setdefault("lr_mode", "paper")
        cfg.setdefault("lr_window", cfg["steps_per_iteration"] * cfg["grad_updates_per_step"])
    return cfg


def policy_bytes(algo: str, params) -> bytes:
    """policy.msgpack: the algorithm's name and its policy parameters."""
    state = {"algo": algo, "params": flax.serialization.to_state_dict(params)}
    return flax.serialization.msgpack_serialize(state)


def load_policy_params(run_dir: str | pathlib.Path, cfg: dict, algo, checkpoint: int | None):
    """The policy parameters of a run: its final policy.msgpack, or those of checkpoint
    `checkpoint` (an iteration). Errors name the file and what did not match."""
    run_dir = pathlib.Path(run_dir)
    template = jax.eval_shape(algo.init, jax.random.PRNGKey(0))
    if checkpoint is None:
        path = run_dir / "policy.msgpack"
        if not path.exists():
            raise CheckpointError(f"{run_dir} has no final policy (missing {path.name}); "
                                  "pass --checkpoint ITERATION or finish the run")  # fmt: skip
        zeros = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template.policy_params)
        try:
            saved = flax.serialization.msgpack_restore(path.read_bytes())
            saved_algo = saved.get("algo", cfg["algo"])  # a file of parameters alone
            params = flax.serialization.from_state_dict(zeros, saved.get("params", saved))
        except Exception as err:
            raise CheckpointError(
                f"{path} is corrupt or not a {cfg['algo']} policy of this config "
                f"({type(err).__name__})"
            ) from err
        if saved_algo != cfg["algo"]:
            raise CheckpointError(
                f"{path} holds a {saved_algo} policy but the run's config says {cfg['algo']}"
            )
        return params
    checkpointer = Checkpointer(run_dir, with_buffer=False)
    steps = checkpointer.all_steps()
    if checkpoint not in steps:
        raise CheckpointError(
            f"no checkpoint {checkpoint} in {checkpointer.directory} (have: "
            f"{', '.join(map(str, steps)) or 'none'})"
        )
    state = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template)
    state, _ = checkpointer.restore(state, step=checkpoint)
    checkpointer.close()
    return state.policy_params


def atomic_write(path: pathlib.Path, data: bytes) -> None:
    """Writes `path` whole or not at all (a temporary file, then a rename); WriteError, with
    the old file intact, if it cannot (a full disk, say)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise WriteError(f"cannot write {path} ({describe(err)}); the files written before "
                         "it are kept") from err  # fmt: skip


def create_runs(out: str | pathlib.Path, cfgs: list[dict], names: list[str]) -> list:
    """Creates the run directories of new runs (config.json in each); refuses before creating
    any if one exists. Returns [(run_dir, cfg, resuming=False)]."""
    dirs = [pathlib.Path(out) / name for name in names]
    if is_writer():
        for run_dir in dirs:
            if run_dir.exists():
                raise FileExistsError(
                    f"run directory {run_dir} already exists; pass --resume {run_dir} or "
                    "another --name"
                )
        for run_dir, cfg in zip(dirs, cfgs, strict=True):
            try:
                run_dir.mkdir(parents=True)
                atomic_write(run_dir / "config.json", json_text(cfg, indent=2).encode())
            except OSError as err:
                raise ValueError(f"cannot create run directory {run_dir}: {err.strerror}") from None
    parallel.sync_processes("run directory created")
    return [(run_dir, cfg, False) for run_dir, cfg in zip(dirs, cfgs, strict=True)]


def is_writer() -> bool:
    """Only process 0 writes logs, the config and the final policy (orbax coordinates the
    checkpoints of every process itself)."""
    return jax.process_index() == 0


def restore_intact(checkpointer: Checkpointer, template):
    """The latest checkpoint that restores. A corrupt newer one is named in a warning and
    moved aside to checkpoints/corrupt_<iteration> (kept, out of the resume's way).
    CheckpointError when none restores (then nothing is moved)."""
    steps = sorted(checkpointer.all_steps(), reverse=True)
    errors = []
    for step in steps:
        try:
            restored = checkpointer.restore(template, step=step)
        except CheckpointError as err:
            errors.append(str(err))
            continue
        if errors:
            folder = checkpointer.directory
            for bad in steps[: len(errors)]:
                os.replace(folder / str(bad), folder / f"corrupt_{bad}")
            checkpointer.reload()
            print(f"warning: {'; '.join(errors)}; moved aside to corrupt_<iteration>; resuming "
                  f"from checkpoint {step}, the newest intact one",
                  file=sys.stderr, flush=True)  # fmt: skip
        return restored
    raise CheckpointError("; ".join(errors) or f"no checkpoint found in {checkpointer.directory}")


def move_later_checkpoints_aside(run_dir: pathlib.Path, iteration: int) -> None:
    """For --resume-from: checkpoints after `iteration` move to checkpoints/abandoned_<n>
    (kept, no longer seen by a resume); CheckpointError if `iteration` has none."""
    folder = run_dir / "checkpoints"
    steps = (
        sorted(int(p.name) for p in folder.glob("*") if p.name.isdigit()) if folder.is_dir() else []
    )
    if iteration not in steps:
        raise CheckpointError(f"no checkpoint {iteration} in {folder} (have: "
                              f"{', '.join(map(str, steps)) or 'none'})")  # fmt: skip
    for step in steps:
        if step > iteration:
            os.replace(folder / str(step), folder / f"abandoned_{step}")
            print(f"moved checkpoint {step} aside to {folder / f'abandoned_{step}'}",
                  file=sys.stderr, flush=True)  # fmt: skip


@functools.lru_cache(maxsize=1)
def source_commit() -> str | None:
    """The git commit of the source tree this package runs from ("+dirty" if it has
    uncommitted changes); outside a git checkout, $ADASAC_SOURCE_COMMIT (for a copy of the
    tree made without .git), else None."""
    import subprocess

    root = pathlib.Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()  # fmt: skip
        status = ["git", "status", "--porcelain", "--untracked-files=no"]
        dirty = subprocess.run(status, cwd=root, capture_output=True, text=True, timeout=10)
        dirty = dirty.stdout
    except (OSError, subprocess.SubprocessError):
        return os.environ.get("ADASAC_SOURCE_COMMIT") or None
    return head + ("+dirty" if dirty.strip() else "")
