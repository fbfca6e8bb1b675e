"""The convergence rule and the interval estimates on synthetic data with known answers."""

import importlib.metadata
import json
import math
import platform

import numpy as np
import pytest

from adasac_jax.evaluation import mean_interval, wilson_interval
from adasac_jax.metrics import ConvergenceRule, convergence, episode_curve, moving_average
from adasac_jax.report import hardware, processor_name
from adasac_jax.stats import iqm_estimate, mean_estimate, probability_of_improvement

N = 1000


def test_moving_average():
    np.testing.assert_allclose(moving_average(np.arange(6.0), 3), [1, 2, 3, 4])


def test_step_converges_where_the_window_is_nine_tenths_past_the_step():
    returns = np.where(np.arange(N) < 400, 0.0, 10.0)
    result = convergence(returns, ConvergenceRule(window=100, band=0.1))
    # MA >= 9 (inside plateau 10 +- 1) once 90 of the last 100 episodes are past the step
    assert result.episodes == 490
    assert result.converged_reward == pytest.approx(10.0)
    assert result.plateau == pytest.approx(10.0) and result.band == pytest.approx(1.0)


def test_exponential_converges_near_its_time_constant_times_log_ten():
    t = np.arange(N)
    returns = 10 * (1 - np.exp(-t / 100))
    result = convergence(returns, ConvergenceRule(window=20, band=0.1))
    # MA_k ~ 10 (1 - e^{-(k - 10.5)/100}) (it lags by (window - 1) / 2); plateau ~10; band =
    # 0.1 x (10 - MA_min): MA enters the band at k = 10.5 + 100 ln(10 / band) ~ 250
    band = 0.1 * (10 - returns[:20].mean())
    assert result.episodes == pytest.approx(10.5 + 100 * np.log(10 / band), abs=2)
    assert result.converged_reward == pytest.approx(np.mean(returns[result.episodes :]))


def test_noisy_plateau_converges_after_the_ramp():
    rng = np.random.default_rng(0)
    t = np.arange(N)
    returns = np.minimum(t / 30, 10.0) + rng.normal(0, 2, N)  # ramp to 10 by episode 300
    result = convergence(returns)
    assert 270 <= result.episodes <= 400
    assert result.converged_reward == pytest.approx(10.0, abs=0.3)


@pytest.mark.parametrize(
    "returns",
    [
        np.arange(N) * 0.01,  # still rising
        5 * np.sin(np.arange(N) / 60),  # oscillating
        np.where(np.arange(N) < 900, 0.0, 10.0),  # a late jump: too short a stable stretch
    ],
    ids=["ramp", "oscillation", "late-jump"],
)
def test_curves_that_never_converge_say_so(returns):
    result = convergence(returns)
    assert result.episodes is None and math.isnan(result.converged_reward)
    assert result.reason


def test_too_short_a_curve_says_so():
    result = convergence(np.ones(150), ConvergenceRule(window=100))
    assert result.episodes is None and "fewer than 2 x window" in result.reason


def test_bad_rule():
    with pytest.raises(ValueError, match="band must be in"):
        convergence(np.ones(500), ConvergenceRule(band=1.5))


def test_episode_curve_expands_iterations_by_finished_episodes():
    rows = [
        {"episodes_finished": 2, "episode/return": 3.0, "episode/success": 0.5,
         "env_steps": 10, "wall_time": 1.0},
        {"episodes_finished": 0, "episode/return": float("nan"), "episode/success": float("nan"),
         "env_steps": 20, "wall_time": 2.0},
        {"episodes_finished": 1, "episode/return": 5.0, "episode/success": 1.0,
         "env_steps": 30, "wall_time": 3.0},
    ]  # fmt: skip
    curve = episode_curve(json.loads(json.dumps(rows)))
    np.testing.assert_allclose(curve.returns, [3, 3, 5])
    np.testing.assert_allclose(curve.success, [0.5, 0.5, 1])
    np.testing.assert_allclose(curve.env_steps, [10, 10, 30])


def test_wilson_interval_known_values():
    low, high = wilson_interval(455, 500)  # 91%: the paper's improved SAC over 500 episodes
    assert low == pytest.approx(0.8813, abs=1e-3) and high == pytest.approx(0.9324, abs=1e-3)
    assert wilson_interval(0, 50)[0] == 0.0 and wilson_interval(50, 50)[1] == 1.0


def test_mean_interval_known_values():
    mean, low, high = mean_interval(np.array([1.0, 2.0, 3.0, 4.0]))
    half = 1.96 * np.std([1, 2, 3, 4], ddof=1) / 2
    assert (mean, low, high) == pytest.approx((2.5, 2.5 - half, 2.5 + half))


def test_bootstrap_intervals_cover_the_truth_and_shrink_with_seeds():
    rng = np.random.default_rng(0)
    few, many = rng.normal(0.8, 0.05, 5), rng.normal(0.8, 0.05, 50)
    m5, (lo5, hi5) = mean_estimate(few, reps=1000).value, mean_estimate(few, reps=1000).interval
    m50 = mean_estimate(many, reps=1000)
    lo50, hi50 = m50.interval
    assert lo5 < m5 < hi5 and lo50 < 0.8 < hi50
    assert hi50 - lo50 < hi5 - lo5
    assert mean_estimate(np.array([np.nan, 0.5])).value == 0.5  # NaN (not converged) dropped
    estimate = iqm_estimate(np.array([0.0, 1.0, 2.0, 3.0, 100.0, 4.0, 5.0, 6.0]), reps=500)
    assert estimate.value == pytest.approx(3.5)  # mean of the middle half 2..5; outlier cut


def test_probability_of_improvement_known_values():
    high, low = np.arange(5.0) + 10, np.arange(5.0)
    assert probability_of_improvement(high, low, reps=200).value == pytest.approx(1.0)
    ones = np.ones(5)
    assert probability_of_improvement(ones, ones, reps=200).value == pytest.approx(0.5)  # ties


def test_hardware_line_names_the_processor_and_the_versions_that_set_the_numbers(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Example CPU 9000\nflags\t: avx\n")
    assert processor_name(str(cpuinfo)) == f"Example CPU 9000 ({platform.machine()})"
    fallback = platform.processor() or platform.machine()
    assert processor_name(str(tmp_path / "missing")) == fallback
    line = hardware("scene dynamic")
    assert f"host: {processor_name()}, " in line and line.endswith(", scene dynamic")
    for package in ("mujoco", "flax", "optax", "numpy"):
        assert f", {package} {importlib.metadata.version(package)}," in line
