"""What the benchmark scripts share: the header line that names the hardware (the one
experiments.py writes, `adasac_jax.report.hardware`), `--set`'s KEY=VALUE parsing into
train.py's (or another dataclass's) fields, the scene fields Brax's trainers must see, and the
timing loop of the scan-timing scripts."""

from __future__ import annotations

import ast
import dataclasses
import time

import jax

from adasac_jax import config, trainer
from adasac_jax.report import hardware

__all__ = [
    "compile_cache", "hardware", "overrides", "scene_overrides", "time_calls", "train_args",
]  # fmt: skip


def compile_cache() -> str:
    """The persistent compile cache's directory, or `off`: a cold start's figure needs it off."""
    return f"compile cache {jax.config.jax_compilation_cache_dir or 'off'}"


def overrides(
    pairs: list[str], fields_of=trainer.TrainArgs, flag: str = "--set", owner: str = "train.py"
) -> dict:
    """`KEY=VALUE` pairs as fields of `fields_of`, train.py's by default
    (`grad_updates_per_step=16`, `hidden=(512,512)`); a bad pair exits naming `flag`, the pair
    and the fields' `owner`."""
    fields = {f.name for f in dataclasses.fields(fields_of)}
    result = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"{flag} {pair!r}: expected KEY=VALUE with KEY a {owner} field")
        try:
            result[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            result[key] = text
    return result


def train_args(algo: str, seed: int, args) -> trainer.TrainArgs:
    """train.py's arguments for one of our runs: the preset, the scene and the `--set` values
    (`args` is the benchmark's parsed command line), with no step budget of its own."""
    return trainer.TrainArgs(
        algo=algo, scene=args.scene, preset=args.preset, seed=seed,
        total_env_steps=10**12, progress=False, **args.set,
    )  # fmt: skip


def scene_overrides(values: dict) -> dict:
    """The values that are scene fields (train.py passes them to envs.SceneConfig), for the
    env a Brax trainer is given: the preset's `lidar_frames` and what the command changes."""
    return {k: v for k, v in values.items() if k in config.SCENE_FIELDS}


def time_calls(run, carry, repeats: int) -> tuple[float, float]:
    """`carry = run(carry, key)` once (compile included), then `repeats` times more with new
    keys: (seconds per timed call, the first call's seconds)."""
    tic = time.perf_counter()
    carry = jax.block_until_ready(run(carry, jax.random.PRNGKey(1)))
    first_s = time.perf_counter() - tic
    tic = time.perf_counter()
    for i in range(repeats):
        carry = run(carry, jax.random.PRNGKey(2 + i))
    jax.block_until_ready(carry)
    return (time.perf_counter() - tic) / repeats, first_s
