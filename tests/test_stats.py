"""Statistics over seeds: n/a below 5 seeds, paired comparisons, Holm's correction, and the
tables experiments.py writes from per-seed results."""

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from adasac_jax import stats
from adasac_jax.report import RunResult, build_table, claims, comparisons, write_runs_csv


def test_below_five_seeds_intervals_iqm_and_p_improvement_are_not_reported():
    four = [0.8, 0.82, 0.85, 0.9]
    assert stats.mean_estimate(four).interval is None
    assert stats.mean_estimate(four).text(100) == "84.2 (n = 4, no interval)"
    assert math.isnan(stats.iqm_estimate(four).value)
    assert math.isnan(stats.probability_of_improvement(four, four).value)
    five = [*four, 0.7]
    estimate = stats.mean_estimate(five)
    low, high = estimate.interval
    assert low < estimate.value < high and low >= 0.7 and high <= 0.9
    assert not math.isnan(stats.iqm_estimate(five).value)


def test_two_seeds_do_not_get_an_interval_from_min_to_max():
    """With two seeds a percentile bootstrap returns exactly [min, max]; we print none."""
    assert stats.mean_estimate([0.78, 0.80]).interval is None


def test_holm_matches_the_textbook_procedure():
    p = [0.01, 0.04, 0.03, 0.005, math.nan]
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1, made monotone
    expected = [0.03, 0.06, 0.06, 0.02, math.nan]
    assert stats.holm(p)[:4] == pytest.approx(expected[:4])
    assert math.isnan(stats.holm(p)[4])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_paired_comparison_uses_common_seeds_and_scipy_tests():
    rng = np.random.default_rng(0)
    ref = {s: 0.8 + 0.02 * rng.standard_normal() for s in range(10)}
    arm = {s: v + 0.1 for s, v in ref.items()}
    arm[99] = 0.0  # a seed the reference lacks is left out
    c = stats.compare("improved_sac", "sac", arm, ref)
    x = np.array([arm[s] for s in range(10)])
    y = np.array([ref[s] for s in range(10)])
    assert c.n == 10 and c.difference.value == pytest.approx(0.1)
    assert c.welch_p == pytest.approx(scipy_stats.ttest_ind(x, y, equal_var=False).pvalue)
    assert c.mann_whitney_p == pytest.approx(scipy_stats.mannwhitneyu(x, y).pvalue)
    (c,) = stats.corrected([c])
    assert c.verdict == "higher"


def test_equal_arms_cannot_be_told_apart_and_few_seeds_get_no_verdict():
    rng = np.random.default_rng(1)
    a = {s: 0.8 + 0.05 * rng.standard_normal() for s in range(10)}
    b = {s: 0.8 + 0.05 * rng.standard_normal() for s in range(10)}
    (c,) = stats.corrected([stats.compare("sac_ar", "sac", a, b)])
    assert c.verdict == "cannot be told apart"
    few = stats.compare("sac_ar", "sac", {0: 0.9, 1: 0.91}, {0: 0.7, 1: 0.72})
    assert few.verdict == "n/a (n < 5)" and few.difference.interval is None


def result(arm, seed, success, conv=math.nan):
    return RunResult(
        arm=arm, seed=seed, success=success, collision=1 - success, timeout=0.0,
        test_return=1.0, validation_success=success, success_stochastic=math.nan,
        success_static=success, success_dense=success, convergence_episodes_success=conv,
        convergence_episodes_return=math.nan, converged_reward=math.nan, env_steps=100,
        episodes=10, grad_steps=400, wall_time=1.0,
    )  # fmt: skip


def test_table_comparisons_and_claims_from_per_seed_results(tmp_path):
    results = [result("sac", s, 0.80 + 0.01 * (s % 3), 400 + s) for s in range(10)]
    results += [result("improved_sac", s, 0.90 + 0.01 * (s % 2), 300 + s) for s in range(10)]
    results += [result("qlearning", s, 0.0) for s in range(3)]
    table = build_table("table2", results)
    assert "| Q-learning | 3 | 0.0 (n = 3, no interval)" in table
    assert "| Improved SAC | 10 | 90.5 [" in table
    rows = comparisons("table2", results)
    assert {(c.arm, c.reference) for c in rows} == {
        ("qlearning", "sac"),
        ("improved_sac", "sac"),
        ("qlearning", "improved_sac"),
    }
    better = next(c for c in rows if c.arm == "improved_sac")
    assert better.verdict == "higher" and better.welch_p_holm >= better.welch_p
    text = "\n".join(claims(results))
    assert "Improved SAC minus SAC: paper +1.8 points; measured 9.6 [" in text
    assert "Improved SAC minus Q-learning" in text and "n/a (n < 5)" in text
    write_runs_csv(tmp_path / "runs.csv", results)
    lines = (tmp_path / "runs.csv").read_text().splitlines()
    assert lines[0].startswith("arm,seed,success,") and len(lines) == 24


def test_a_convergence_claim_with_too_few_converged_seeds_says_not_testable():
    # SAC converges on 2 seeds only: no percentage of a NaN mean, no verdict, a plain reason.
    conv_sac = [400.0, 410.0] + [math.nan] * 8
    results = [result("sac", s, 0.8 + 0.01 * (s % 3), conv_sac[s]) for s in range(10)]
    results += [result("improved_sac", s, 0.8 + 0.01 * (s % 2), 300 + s) for s in range(10)]
    text = "\n".join(claims(results))
    line = next(t for t in text.splitlines() if t.startswith("- Convergence episodes"))
    assert "both converged under the rule on 2 common seed(s)" in line
    assert "**not testable**" in line and "nan" not in line.lower()


def test_fixed_average_weights_are_the_time_average_of_the_logged_ones(tmp_path):
    import json

    from adasac_jax.report import mean_adaptive_weights

    for name, w1 in (("a", 0.40), ("b", 0.44)):
        run = tmp_path / name
        run.mkdir()
        rows = [{"weight/w1": w1, "weight/w2": 0.2, "weight/w3": 0.8 - w1}] * 3
        (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
    assert mean_adaptive_weights([tmp_path / "a", tmp_path / "b"]) == (0.42, 0.2, 0.38)
    with pytest.raises(ValueError, match="no logged adaptive weights"):
        (tmp_path / "c").mkdir()
        (tmp_path / "c" / "metrics.jsonl").write_text(json.dumps({"iteration": 1}))
        mean_adaptive_weights([tmp_path / "c"])


def test_a_loss_growing_a_millionfold_warns_once_naming_it():
    from adasac_jax.loop import LossWatch

    watch = LossWatch()
    assert watch.check(3, {"iteration": 1, "loss/critic": 2.0, "loss/actor": -1.0}) == []
    assert watch.check(3, {"iteration": 2, "loss/critic": 1.9e6, "loss/actor": None}) == []
    (message,) = watch.check(3, {"iteration": 3, "loss/critic": 3e24, "loss/actor": -1.2})
    assert "seed 3: loss/critic = 3e+24 at iteration 3" in message and "first value (2)" in message
    assert watch.check(3, {"iteration": 4, "loss/critic": 5e33}) == []  # once
    assert watch.check(4, {"iteration": 1, "loss/critic": 5e33}) == []  # another seed's first
