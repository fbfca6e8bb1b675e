"""Tables 2 and 3 of the paper from finished run directories: multi-seed statistics with
stratified-bootstrap intervals, IQM and probability of improvement (rliable), and plots."""

from __future__ import annotations

import csv
import dataclasses
import importlib.metadata
import json
import math
import os
import pathlib
import platform

import numpy as np

from adasac_jax.metrics import ConvergenceRule, convergence, episode_curve, read_metrics

TABLES = {
    "table2": ("qlearning", "ppo", "sac", "improved_sac"),
    "table3": ("sac", "sac_ar", "sac_alr", "improved_sac"),
}
LABELS = {
    "qlearning": "Q-learning",
    "ppo": "PPO",
    "sac": "SAC",
    "sac_ar": "SAC + adaptive reward",
    "sac_alr": "SAC + adaptive LR",
    "improved_sac": "Improved SAC",
}
# The paper's reported values: (success %, convergence episodes, average converged reward).
PAPER = {
    "table2": {
        "qlearning": (78.3, 682, 86.42),
        "ppo": (85.6, 526, 92.75),
        "sac": (89.2, 458, 96.38),
        "improved_sac": (91.0, 328, 102.64),
    },
    "table3": {
        "sac": (89.2, 458, None),
        "sac_ar": (90.1, 396, None),
        "sac_alr": (89.7, 362, None),
        "improved_sac": (91.0, 328, None),
    },
}
REFERENCE = "improved_sac"


def hardware(*details: str) -> str:
    """One line naming where a figure was measured: the accelerator and how many, the host's
    processor and cores, the versions of JAX and of the libraries that set the numbers (a
    CPU's training runs repeat exactly only on the same processor and versions), then
    `details` (the scene, the sizes...)."""
    import jax

    device = jax.devices()[0]
    named = [
        f"device: {device.platform} {device.device_kind} x{jax.device_count()}",
        f"host: {processor_name()}, {os.cpu_count()} cores",
        f"jax {jax.__version__}",
        *(f"{name} {_version(name)}" for name in ("mujoco", "flax", "optax", "numpy")),
    ]
    return ", ".join([*named, *details])


def processor_name(cpuinfo_path: str = "/proc/cpuinfo") -> str:
    """The CPU's model name where Linux tells it (/proc/cpuinfo), else what `platform` does."""
    try:
        with open(cpuinfo_path) as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} ({platform.machine()})"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


@dataclasses.dataclass(frozen=True)
class RunResult:
    algo: str
    seed: int
    success: float
    """Test success rate (0..1) of the final deterministic policy."""
    collision: float
    convergence_episodes: float
    """NaN when the run did not converge under the rule."""
    converged_reward: float
    eval_return: float
    env_steps: int
    episodes: int
    wall_time: float


def load_run(run_dir: pathlib.Path, rule: ConvergenceRule) -> RunResult:
    config = json.loads((run_dir / "config.json").read_text())
    final = json.loads((run_dir / "final.json").read_text())
    conv = convergence(episode_curve(read_metrics(run_dir)).returns, rule)
    ev = final["eval"]
    return RunResult(
        algo=config["algo"],
        seed=int(config["seed"]),
        success=ev["success_rate"]["value"],
        collision=ev["collision_rate"]["value"],
        convergence_episodes=math.nan if conv.episodes is None else float(conv.episodes),
        converged_reward=conv.converged_reward,
        eval_return=ev["return"]["value"],
        env_steps=int(final["env_steps"]),
        episodes=int(final["episodes"]),
        wall_time=float(final["wall_time"]),
    )


def _rliable_estimate(scores, aggregate, reps: int, seed: int) -> tuple[float, float, float]:
    """Point estimate and 95% stratified-bootstrap interval of `aggregate` over `scores` (a
    (runs, 1) array, or a pair of them for a comparison), through rliable."""
    from rliable import library as rly

    np.random.seed(seed)  # rliable draws from numpy's global generator
    point, interval = rly.get_interval_estimates({"x": scores}, aggregate, reps=reps)
    low, high = np.ravel(interval["x"])
    return (float(np.ravel(point["x"])[0]), float(low), float(high))


def bootstrap_mean(values: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, ...]:
    """Mean and 95% percentile-bootstrap interval over runs, through rliable (NaNs dropped)."""
    from rliable import metrics

    values = np.asarray(values, float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return (math.nan, math.nan, math.nan)
    if values.size == 1:
        return (float(values[0]),) * 3
    return _rliable_estimate(values[:, None], metrics.aggregate_mean, reps, seed)


def iqm(values: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Interquartile mean over runs with its 95% bootstrap interval (rliable)."""
    from rliable import metrics

    return _rliable_estimate(np.asarray(values, float)[:, None], metrics.aggregate_iqm, reps, seed)


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """P(a run of x scores higher than a run of y), with a 95% bootstrap interval (rliable)."""
    from rliable import metrics

    pair = (np.asarray(x, float)[:, None], np.asarray(y, float)[:, None])
    return _rliable_estimate(pair, metrics.probability_of_improvement, reps, seed)


def _fmt(stat: tuple[float, ...], scale: float = 1.0, digits: int = 1) -> str:
    value, low, high = (scale * v for v in stat)
    if math.isnan(value):
        return "n/a"
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def build_table(table: str, results: list[RunResult], reps: int = 2000) -> tuple[str, list[dict]]:
    """Markdown and CSV rows of one table over the runs of its algorithms."""
    algos = [a for a in TABLES[table] if any(r.algo == a for r in results)]
    by_algo = {a: [r for r in results if r.algo == a] for a in algos}
    rows = []
    for algo in algos:
        runs = by_algo[algo]
        success = np.array([r.success for r in runs])
        conv = np.array([r.convergence_episodes for r in runs])
        row = {
            "algorithm": algo,
            "seeds": len(runs),
            "success": bootstrap_mean(success, reps),
            "success_iqm": iqm(success, reps),
            "collision": bootstrap_mean(np.array([r.collision for r in runs]), reps),
            "converged_runs": int(np.isfinite(conv).sum()),
            "convergence_episodes": bootstrap_mean(conv, reps),
            "converged_reward": bootstrap_mean(np.array([r.converged_reward for r in runs]), reps),
            "env_steps": float(np.mean([r.env_steps for r in runs])),
            "wall_time": float(np.mean([r.wall_time for r in runs])),
        }
        if REFERENCE in by_algo and algo != REFERENCE:
            ref = np.array([r.success for r in by_algo[REFERENCE]])
            row["p_improvement"] = probability_of_improvement(ref, success, reps)
        rows.append(row)

    paper = PAPER[table]
    head = ("| algorithm | seeds | success % | IQM success % | collision % | converged runs | "
            "convergence episodes | avg converged reward | env steps | wall s | "
            "P(improved SAC > this) | paper: success %, conv. episodes, reward |")  # fmt: skip
    lines = [head, "|" + "---|" * 12]
    for row in rows:
        p = paper.get(row["algorithm"])
        p_text = ", ".join("n/a" if v is None else str(v) for v in p) if p else ""
        lines.append(
            f"| {LABELS[row['algorithm']]} | {row['seeds']} | {_fmt(row['success'], 100)} | "
            f"{_fmt(row['success_iqm'], 100)} | {_fmt(row['collision'], 100)} | "
            f"{row['converged_runs']}/{row['seeds']} | {_fmt(row['convergence_episodes'], 1, 0)} | "
            f"{_fmt(row['converged_reward'], 1, 2)} | {row['env_steps']:,.0f} | "
            f"{row['wall_time']:,.0f} | {_fmt(row.get('p_improvement', (math.nan,) * 3), 1, 2)} | "
            f"{p_text} |"
        )
    flat = []
    for row in rows:
        out = {"algorithm": row["algorithm"], "seeds": row["seeds"]}
        for key, value in row.items():
            if isinstance(value, tuple):
                out.update({key: value[0], f"{key}_low": value[1], f"{key}_high": value[2]})
            elif key not in out:
                out[key] = value
        flat.append(out)
    return "\n".join(lines), flat


def claims(results: list[RunResult]) -> list[str]:
    """Our numbers for the paper's two headline claims."""

    def mean_of(algo, field):
        values = np.array([getattr(r, field) for r in results if r.algo == algo], float)
        values = values[np.isfinite(values)]
        return float(values.mean()) if values.size else math.nan

    mean = {a: mean_of(a, "success") for a in LABELS}
    conv = {a: mean_of(a, "convergence_episodes") for a in LABELS}
    lines = []
    if np.isfinite(mean["improved_sac"]) and np.isfinite(mean["qlearning"]):
        diff = 100 * (mean["improved_sac"] - mean["qlearning"])
        lines.append(f"- Success rate, improved SAC minus Q-learning: {diff:+.1f} points "
                     "(paper: +12.7).")  # fmt: skip
    if np.isfinite(conv["improved_sac"]) and np.isfinite(conv["sac"]):
        change = 100 * (conv["improved_sac"] - conv["sac"]) / conv["sac"]
        lines.append(f"- Convergence episodes, improved SAC vs SAC: {change:+.1f}% "
                     "(paper: -28.3%), over converged runs only.")  # fmt: skip
    else:
        lines.append("- Convergence episodes, improved SAC vs SAC: not comparable (a method "
                     "has no converged run under the rule).")  # fmt: skip
    return lines


def write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    keys = sorted({k for row in rows for k in row}, key=lambda k: (k != "algorithm", k))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def plot_curves(table: str, run_dirs: dict[str, list[pathlib.Path]], path: pathlib.Path,
                window: int = 100) -> None:  # fmt: skip
    """Training return and success vs episodes, env steps and wall time: the mean over seeds
    of each run's moving average, with a band from the 2.5th to 97.5th percentile of a
    bootstrap over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from adasac_jax.metrics import moving_average

    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    rng = np.random.default_rng(0)
    for algo in TABLES[table]:
        dirs = run_dirs.get(algo, [])
        curves = [episode_curve(read_metrics(d)) for d in dirs]
        curves = [c for c in curves if c.returns.size > window]
        if not curves:
            continue
        n = min(c.returns.size for c in curves)
        for row, key in enumerate(("returns", "success")):
            ma = np.stack([moving_average(getattr(c, key)[:n], window) for c in curves])
            xs = {
                "episodes": np.arange(window, n + 1),
                "env steps": np.mean([c.env_steps[window - 1 : n] for c in curves], 0),
                "wall time (s)": np.mean([c.wall_time[window - 1 : n] for c in curves], 0),
            }
            mean = ma.mean(0)
            boot = ma[rng.integers(0, len(ma), (500, len(ma)))].mean(1)
            low, high = np.percentile(boot, [2.5, 97.5], axis=0)
            for col, (xlabel, x) in enumerate(xs.items()):
                ax = axes[row, col]
                ax.plot(x, mean, label=f"{LABELS[algo]} ({len(curves)} seeds)")
                ax.fill_between(x, low, high, alpha=0.2)
                ax.set_xlabel(xlabel)
                ax.set_ylabel(f"training {'return' if key == 'returns' else 'success'} "
                              f"(moving average of {window} episodes)")  # fmt: skip
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_bars(rows: list[dict], path: pathlib.Path) -> None:
    """Final test success rate per algorithm with its bootstrap interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    names = [LABELS[r["algorithm"]] for r in rows]
    value = np.array([100 * r["success"] for r in rows])
    low = np.array([100 * r["success_low"] for r in rows])
    high = np.array([100 * r["success_high"] for r in rows])
    ax.bar(names, value, yerr=[value - low, high - value], capsize=4)
    ax.set_ylabel("test success rate (%), mean over seeds, 95% CI")
    ax.set_ylim(0, 100)
    ax.tick_params(axis="x", rotation=20)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
