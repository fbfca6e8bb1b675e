"""Learning-curve metrics of the paper, made precise (docs/metrics.md): convergence episodes
and the average converged reward, computed from a run's metrics.jsonl."""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import pathlib

import numpy as np


@dataclasses.dataclass(frozen=True)
class ConvergenceRule:
    """When a return curve counts as converged.

    With MA_k the mean return of training episodes k - window + 1 .. k, the plateau P the
    mean of MA over the last `tail` fraction of the episodes, and the band B = `band` times
    the range (max - min) of MA: the run converged at the first episode count k after which
    MA stays within P +- B until the end, provided that this stable stretch covers at least
    `min_stable` of all episodes. Otherwise it did not converge (a curve still rising or
    oscillating at the end), and no number is returned.
    """

    window: int = 100
    band: float = 0.1
    tail: float = 0.1
    min_stable: float = 0.2

    def validate(self) -> ConvergenceRule:
        if self.window < 1:
            raise ValueError(f"window must be positive, got {self.window}")
        for key in ("band", "tail", "min_stable"):
            if not 0 < getattr(self, key) < 1:
                raise ValueError(f"{key} must be in (0, 1), got {getattr(self, key)}")
        return self


@dataclasses.dataclass(frozen=True)
class Convergence:
    episodes: int | None
    """Completed training episodes at the convergence point; None if it did not converge."""
    converged_reward: float
    """Mean episode return after the convergence point (NaN if it did not converge)."""
    plateau: float
    band: float
    reason: str
    """Why there is no convergence point ('' when there is one)."""


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """MA[i] = mean(values[i - window + 1 .. i]) for i >= window - 1 (length n - window + 1)."""
    csum = np.cumsum(np.concatenate([[0.0], np.asarray(values, float)]))
    return (csum[window:] - csum[:-window]) / window


def convergence(returns: np.ndarray, rule: ConvergenceRule = ConvergenceRule()) -> Convergence:
    """Applies `rule` to per-episode returns in the order the episodes finished."""
    rule = rule.validate()
    returns = np.asarray(returns, float)
    n = returns.size
    nan = math.nan
    if n < 2 * rule.window:
        return Convergence(None, nan, nan, nan, f"{n} episodes, fewer than 2 x window")
    ma = moving_average(returns, rule.window)  # ma[j] ends at episode j + window (1-based)
    tail = max(1, int(round(rule.tail * n)))
    plateau = float(ma[-tail:].mean())
    band = rule.band * float(ma.max() - ma.min())
    outside = np.nonzero(np.abs(ma - plateau) > band)[0]
    first_stable = 0 if outside.size == 0 else int(outside[-1]) + 1
    episode = first_stable + rule.window
    if n - episode < rule.min_stable * n:
        return Convergence(None, nan, plateau, band, "return still changing at the end")
    return Convergence(episode, float(returns[episode:].mean()), plateau, band, "")


@dataclasses.dataclass(frozen=True)
class Curve:
    """Per-episode training returns with where each episode ended (env steps, wall time)."""

    returns: np.ndarray
    success: np.ndarray
    env_steps: np.ndarray
    wall_time: np.ndarray


def read_metrics(
    run_dir: str | pathlib.Path, up_to_iteration: int | None = None, missing_ok: bool = False
) -> list[dict]:
    """A run's metrics.jsonl rows (or those of metrics.jsonl.gz, as results/ keeps them), up
    to iteration `up_to_iteration` if given; a line cut by a kill is skipped. Without either
    file: FileNotFoundError, or no rows with `missing_ok`."""
    run_dir = pathlib.Path(run_dir)
    path = run_dir / "metrics.jsonl"
    if path.exists():
        text = path.read_text()
    elif path.with_suffix(".jsonl.gz").exists():
        text = gzip.decompress(path.with_suffix(".jsonl.gz").read_bytes()).decode()
    elif missing_ok:
        return []
    else:
        raise FileNotFoundError(f"no metrics.jsonl in {run_dir}")
    rows = []
    for line in text.splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if up_to_iteration is None or row["iteration"] <= up_to_iteration:
            rows.append(row)
    return rows


def _number(value) -> float:
    """A logged value as a float: null (a missing value in strict JSON) is NaN."""
    return math.nan if value is None else float(value)


def episode_curve(rows: list[dict]) -> Curve:
    """Expands iteration rows into one entry per finished episode.

    An iteration row holds the mean return (and success) of the episodes that finished in it;
    each of those episodes gets that mean, so window sums that span whole iterations are exact.
    """
    counts = np.array([int(r.get("episodes_finished", 0)) for r in rows])

    def expand(key):
        pairs = zip(rows, counts, strict=True)
        values = np.array([_number(r.get(key)) if c else 0.0 for r, c in pairs])
        return np.repeat(values.astype(float), counts)

    return Curve(
        returns=expand("episode/return"),
        success=expand("episode/success"),
        env_steps=expand("env_steps"),
        wall_time=expand("wall_time"),
    )
