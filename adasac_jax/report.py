"""Tables 2 and 3 of the paper from finished run directories: per-seed data, means with
bootstrap intervals (from 5 seeds up), paired comparisons with Holm-corrected p-values, the
adaptive learning rate's multiplier, and plots."""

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

from adasac_jax import stats
from adasac_jax.metrics import ConvergenceRule, convergence, episode_curve, read_metrics
from adasac_jax.tables import PAPER, REFERENCES, TABLES, label
from envs.reward import WEIGHT_KEYS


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
        *(f"{name} {package_version(name)}" for name in ("mujoco", "flax", "optax", "numpy")),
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


def package_version(package: str) -> str:
    """An installed package's version, or 'not installed'."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


@dataclasses.dataclass(frozen=True)
class RunResult:
    """One finished run, as a row of the per-run CSV."""

    arm: str
    seed: int
    success: float
    """Test success rate (0..1) of the final deterministic policy."""
    collision: float
    timeout: float
    test_return: float
    validation_success: float
    """Mean success of the last periodic validation evaluations (NaN if none ran)."""
    success_stochastic: float
    """Test success with sampled actions (NaN unless the run tested it)."""
    success_static: float
    success_dense: float
    convergence_episodes_success: float
    """Convergence episodes of the training success curve (NaN: did not converge)."""
    convergence_episodes_return: float
    converged_reward: float
    env_steps: int
    episodes: int
    grad_steps: int
    wall_time: float


CSV_COLUMNS = tuple(f.name for f in dataclasses.fields(RunResult))


def load_run(arm: str, run_dir: pathlib.Path, rule: ConvergenceRule) -> RunResult:
    config = json.loads((run_dir / "config.json").read_text())
    final = json.loads((run_dir / "final.json").read_text())
    curve = episode_curve(read_metrics(run_dir))
    by_return = convergence(curve.returns, rule)
    by_success = convergence(curve.success, rule)

    def rate(name, key="success_rate"):
        return final[name][key]["value"] if name in final else math.nan

    def episodes(conv):
        return math.nan if conv.episodes is None else float(conv.episodes)

    return RunResult(
        arm=arm,
        seed=int(config["seed"]),
        success=rate("eval"),
        collision=rate("eval", "collision_rate"),
        timeout=rate("eval", "timeout_rate"),
        test_return=rate("eval", "return"),
        validation_success=final.get("validation", {}).get("success_rate", math.nan),
        success_stochastic=rate("eval_stochastic"),
        success_static=rate("eval_static"),
        success_dense=rate("eval_dense"),
        convergence_episodes_success=episodes(by_success),
        convergence_episodes_return=episodes(by_return),
        converged_reward=by_return.converged_reward,
        env_steps=int(final["env_steps"]),
        episodes=int(final["episodes"]),
        grad_steps=int(final.get("grad_steps", 0)),
        wall_time=float(final["wall_time"]),
    )


def write_runs_csv(path: pathlib.Path, results: list[RunResult]) -> None:
    """One row per run: arm, seed, then every metric (NaN written as an empty cell)."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(CSV_COLUMNS)
        for r in sorted(results, key=lambda r: (r.arm, r.seed)):
            values = dataclasses.astuple(r)
            writer.writerow(["" if isinstance(v, float) and math.isnan(v) else v for v in values])


METRIC_COLUMNS = (
    ("success", "test success %", 100.0, 1),
    ("collision", "collision %", 100.0, 1),
    ("timeout", "timeout %", 100.0, 1),
    ("validation_success", "validation success % (last evals)", 100.0, 1),
    ("success_static", "static %", 100.0, 1),
    ("success_dense", "dense %", 100.0, 1),
    ("success_stochastic", "stochastic %", 100.0, 1),
    ("convergence_episodes_success", "conv. episodes (success)", 1.0, 0),
    ("convergence_episodes_return", "conv. episodes (return)", 1.0, 0),
)
"""(RunResult field, column title, scale, digits) of the main table."""


def by_arm(results: list[RunResult]) -> dict[str, list[RunResult]]:
    out: dict[str, list[RunResult]] = {}
    for r in results:
        out.setdefault(r.arm, []).append(r)
    return out


def build_table(table: str, results: list[RunResult]) -> str:
    """The main table: one row per arm, mean over seeds [95% bootstrap interval] per metric
    (n/a below 5 seeds), converged runs, IQM of test success and the paper's numbers."""
    groups = by_arm(results)
    arms = [a for a in TABLES[table] if a in groups]
    head = ["arm", "seeds", *[c[1] for c in METRIC_COLUMNS], "IQM test success %",
            "converged (success / return)", "env steps", "grad updates",
            "P(improved SAC > this)", "paper: success %, "
            "conv. episodes, reward"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for arm in arms:
        runs = groups[arm]
        cells = [label(arm), str(len(runs))]
        for field, _, scale, digits in METRIC_COLUMNS:
            values = [getattr(r, field) for r in runs]
            estimate = stats.mean_estimate(values)
            cells.append(estimate.text(scale, digits))
        iqm = stats.iqm_estimate([r.success for r in runs])
        cells.append(iqm.text(100.0) if iqm.n >= stats.MIN_SEEDS else stats.NOT_ENOUGH)
        conv_s = sum(np.isfinite(r.convergence_episodes_success) for r in runs)
        conv_r = sum(np.isfinite(r.convergence_episodes_return) for r in runs)
        cells.append(f"{conv_s} / {conv_r} of {len(runs)}")
        cells.append(f"{np.mean([r.env_steps for r in runs]):,.0f}")
        cells.append(f"{np.mean([r.grad_steps for r in runs]):,.0f}")
        reference = groups.get("improved_sac")
        if arm == "improved_sac" or reference is None:
            cells.append("")
        else:
            p = stats.probability_of_improvement([r.success for r in reference],
                                                 [r.success for r in runs])  # fmt: skip
            cells.append(p.text(1.0, 2) if p.interval else stats.NOT_ENOUGH)
        paper = PAPER.get(arm)
        cells.append(", ".join("n/a" if v is None else str(v) for v in paper) if paper else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


COMPARED = (
    ("success", "test success", 100.0, " points"),
    ("convergence_episodes_success", "convergence episodes (success)", 1.0, " episodes"),
)


def comparisons(table: str, results: list[RunResult], field: str = "success") -> list:
    """Every arm of the table against each reference arm on `field`, Holm-corrected over
    the table's comparisons."""
    groups = by_arm(results)
    values = {a: {r.seed: getattr(r, field) for r in runs} for a, runs in groups.items()}
    out = []
    for reference in REFERENCES:
        if reference not in groups:
            continue
        for arm in TABLES[table]:
            if arm == reference or arm not in groups:
                continue
            if reference == "improved_sac" and arm == "sac":
                continue  # the pair improved_sac vs sac is compared once, against SAC
            out.append(stats.compare(arm, reference, values[arm], values[reference]))
    return stats.corrected(out)


def comparison_table(table: str, results: list[RunResult]) -> str:
    lines = []
    for field, title, scale, unit in COMPARED:
        rows = comparisons(table, results, field)
        if not rows:
            continue
        lines += [f"Paired differences in {title} (arm minus reference, same seeds), p-values "
                  f"Holm-corrected over the {len(rows)} comparisons:", "",
                  "| arm | reference | seeds | difference [95% CI] | Welch p (Holm) | "
                  "Mann-Whitney p (Holm) | verdict |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for c in rows:
            lines.append(
                f"| {label(c.arm)} | {label(c.reference)} | {c.n} | "
                f"{c.difference.text(scale, 1)}{unit} | {_p(c.welch_p)} ({_p(c.welch_p_holm)}) | "
                f"{_p(c.mann_whitney_p)} ({_p(c.mann_whitney_p_holm)}) | {c.verdict} |"
            )
        lines.append("")
    return "\n".join(lines)


def _p(p: float) -> str:
    return "n/a" if math.isnan(p) else f"{p:.3g}"


def sensitivity_table(arm_dirs: dict[str, list[pathlib.Path]], bands=(0.2, 0.3),
                      window: int = 100) -> str:  # fmt: skip
    """Convergence episodes (training success) under other bands than the table's 0.1: a
    sensitivity check, not the reported number (the band was fixed before looking)."""
    lines = ["| arm | " + " | ".join(f"band {b}: converged, mean episodes" for b in bands) + " |",
             "|" + "---|" * (len(bands) + 1)]  # fmt: skip
    for arm, dirs in arm_dirs.items():
        cells = [label(arm)]
        for band in bands:
            rule = ConvergenceRule(window=window, band=band).validate()
            eps = [convergence(episode_curve(read_metrics(d)).success, rule).episodes
                   for d in dirs]  # fmt: skip
            done = [e for e in eps if e is not None]
            cells.append(f"{len(done)}/{len(eps)}, "
                         f"{np.mean(done):.0f}" if done else f"0/{len(eps)}, n/a")  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def learning_rate_summary(arm_dirs: dict[str, list[pathlib.Path]]) -> str:
    """Quantiles of the adaptive multiplier eta_t / eta_0 over every logged iteration of every
    seed, and the fraction of ratios clipped or forced to 1, for the arms that adapt it."""
    lines = ["| arm | iterations | p5 | p25 | p50 | p75 | p95 | ratios clipped | forced to 1 |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    found = False
    for arm, dirs in arm_dirs.items():
        multipliers, ratios, clipped, forced = [], 0, 0, 0
        for d in dirs:
            rows = read_metrics(d)
            multipliers += [r["lr_multiplier"] for r in rows if "lr_multiplier" in r]
            if rows and "lr/ratios" in rows[-1]:
                ratios += rows[-1]["lr/ratios"]
                clipped += rows[-1]["lr/clipped"]
                forced += rows[-1]["lr/forced"]
        if not ratios:
            continue
        found = True
        q = stats.quantiles(multipliers)
        lines.append(f"| {label(arm)} | {len(multipliers):,} | "
                     + " | ".join(f"{q[k]:.3f}" for k in ("p5", "p25", "p50", "p75", "p95"))
                     + f" | {clipped / ratios:.1%} | {forced / ratios:.1%} |")  # fmt: skip
    return "\n".join(lines) if found else ""


def mean_adaptive_weights(run_dirs: list[pathlib.Path]) -> tuple[float, float, float]:
    """The time-average of the logged adaptive weights (weight/w1..w3) over every iteration
    of the runs, normalised to sum to 1 (sac_fixed_avg's fixed weights)."""
    sums, count = np.zeros(3), 0
    for d in run_dirs:
        for r in read_metrics(d):
            if all(key in r for key in WEIGHT_KEYS):
                sums += [r[key] for key in WEIGHT_KEYS]
                count += 1
    if count == 0:
        raise ValueError(f"no logged adaptive weights in {', '.join(map(str, run_dirs))}")
    w1, w2 = (round(float(w), 4) for w in sums[:2] / sums.sum())
    return (w1, w2, round(1.0 - w1 - w2, 4))  # four decimals, summing to 1


def claims(results: list[RunResult]) -> list[str]:
    """The paper's claims, claim by claim: what it states, what we measured, the verdict."""
    groups = by_arm(results)
    values = {a: {r.seed: r.success for r in runs} for a, runs in groups.items()}
    conv = {a: {r.seed: r.convergence_episodes_success for r in runs} for a, runs in groups.items()}
    pairs = [("improved_sac", "qlearning"), ("improved_sac", "ppo"), ("improved_sac", "sac"),
             ("sac_ar", "sac"), ("sac_alr", "sac"), ("sac_fixed_avg", "sac"),
             ("improved_sac", "sac_fixed_avg")]  # fmt: skip
    rows = [stats.compare(a, b, values[a], values[b]) for a, b in pairs
            if a in values and b in values]  # fmt: skip
    conv_rows = [stats.compare("improved_sac", b, conv["improved_sac"], conv[b])
                 for b in ("sac", "qlearning") if "improved_sac" in conv and b in conv]  # fmt: skip
    family = stats.corrected(rows + conv_rows)
    paper_diff = {("improved_sac", "qlearning"): "+12.7 points", ("improved_sac", "ppo"):
                  "+5.4 points", ("improved_sac", "sac"): "+1.8 points", ("sac_ar", "sac"):
                  "+0.9 points", ("sac_alr", "sac"): "+0.5 points"}  # fmt: skip
    lines = [f"Claims tested ({len(family)} comparisons, Holm-corrected together):", ""]
    for c in family[: len(rows)]:
        said = paper_diff.get((c.arm, c.reference), "not in the paper (our control)")
        lines.append(f"- Test success, {label(c.arm)} minus {label(c.reference)}: paper "
                     f"{said}; measured {c.difference.text(100.0)} points over {c.n} seeds, "
                     f"Welch p = {_p(c.welch_p_holm)} (Holm): **{_verdict_word(c)}**.")  # fmt: skip
    for c in family[len(rows) :]:
        said = "-28.3%" if c.reference == "sac" else "-51.9%"
        head = (f"- Convergence episodes (training success), {label(c.arm)} vs "
                f"{label(c.reference)}: paper {said}; ")  # fmt: skip
        if c.n < stats.MIN_SEEDS:
            lines.append(
                head + f"both converged under the rule on {c.n} common seed(s), fewer "
                f"than {stats.MIN_SEEDS}: **not testable** with this rule (the band "
                "sensitivity rows below show how many converge with a wider band)."
            )
            continue
        ref_mean = float(np.mean(stats.finite(list(conv[c.reference].values()))))
        lines.append(head + f"measured {c.difference.text(1.0, 0)} episodes "
                     f"({100 * c.difference.value / ref_mean:+.1f}% of {label(c.reference)}'s "
                     f"mean) over the {c.n} seeds where both converged, Welch p = "
                     f"{_p(c.welch_p_holm)} (Holm): **{_verdict_word(c)}**.")  # fmt: skip
    return lines


def _verdict_word(c: stats.Comparison) -> str:
    if c.verdict in ("higher", "lower"):
        return f"{label(c.arm)} {c.verdict}"
    return c.verdict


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
                ax.plot(x, mean, label=f"{label(algo)} ({len(curves)} seeds)")
                ax.fill_between(x, low, high, alpha=0.2)
                ax.set_xlabel(xlabel)
                ax.set_ylabel(f"training {'return' if key == 'returns' else 'success'} "
                              f"(moving average of {window} episodes)")  # fmt: skip
    if axes[0, 0].get_legend_handles_labels()[0]:
        axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_bars(table: str, results: list[RunResult], path: pathlib.Path) -> None:
    """Final test success per arm: every seed as a dot, the mean as a bar, its 95% bootstrap
    interval from 5 seeds up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = by_arm(results)
    arms = [a for a in TABLES[table] if a in groups]
    fig, ax = plt.subplots(figsize=(7, 4))
    for x, arm in enumerate(arms):
        values = 100 * np.array([r.success for r in groups[arm]])
        estimate = stats.mean_estimate(values)
        ax.bar(x, estimate.value, color="C0", alpha=0.5)
        if estimate.interval is not None:
            low, high = estimate.interval
            ax.errorbar(x, estimate.value, [[estimate.value - low], [high - estimate.value]],
                        color="k", capsize=4)  # fmt: skip
        ax.scatter(np.full(values.size, x), values, color="k", s=8, zorder=3)
    ax.set_xticks(range(len(arms)), [label(a) for a in arms], rotation=20, ha="right")
    ax.set_ylabel("test success rate (%): seeds, mean, 95% CI")
    ax.set_ylim(0, 100)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
