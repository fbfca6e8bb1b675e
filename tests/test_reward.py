"""Reward terms and weightings against hand-computed values (paper section 3.1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import reward as R
from envs.config import RewardConfig

FIXED = RewardConfig(weighting="fixed")
ADAPTIVE = RewardConfig(weighting="adaptive")


def terms(cfg, d_obs, a=(0.5, 0.0), prev=(0.0, 0.5), success=False, collision=False):
    return R.reward_terms(
        cfg, jnp.array(1.0), jnp.array(0.98), jnp.array(d_obs), jnp.array(a), jnp.array(prev),
        jnp.array(success), jnp.array(collision),
    )  # fmt: skip


def test_terms_by_hand():
    t = terms(FIXED, d_obs=1.2)
    assert float(t["r_dis"]) == pytest.approx(0.02)
    assert float(t["r_obs"]) == pytest.approx(0.1 * 1.2)  # lambda * d_obs outside d_safe
    assert float(t["r_smo"]) == pytest.approx(-(0.25 + 0.25))
    assert float(t["goal"]) == 0 and float(t["collision"]) == 0
    inside = terms(FIXED, d_obs=0.3)
    assert float(inside["r_obs"]) == pytest.approx(-1.0)  # -R_collide inside d_safe = 0.5
    edge = terms(FIXED, d_obs=0.5)
    assert float(edge["r_obs"]) == pytest.approx(0.05)  # d_obs >= d_safe is outside


def test_fixed_weights_and_total():
    w = R.reward_weights(FIXED, jnp.array(0.9), jnp.array(0.9))
    np.testing.assert_allclose(np.asarray(w), [0.5, 0.3, 0.2])
    t = terms(FIXED, d_obs=1.2, success=True)
    total = float(R.total_reward(FIXED, t, w))
    by_hand = 0.5 * (0.02 / 0.022) + 0.3 * 0.12 + 0.2 * 0.25 * (-0.5) + 10.0
    assert total == pytest.approx(by_hand, rel=1e-5)
    t = terms(FIXED, d_obs=0.1, collision=True)
    by_hand = 0.5 * (0.02 / 0.022) + 0.3 * -1.0 + 0.2 * 0.25 * (-0.5) - 10.0
    assert float(R.total_reward(FIXED, t, w)) == pytest.approx(by_hand, rel=1e-5)


@pytest.mark.parametrize(
    "density, proximity, expected",
    [
        (0.0, 0.0, (0.40, 0.20, 0.40)),  # open space, goal far: w3 takes the rest
        (1.0, 0.0, (0.40, 0.35, 0.25)),  # dense obstacles raise w2
        (0.0, 1.0, (0.55, 0.20, 0.25)),  # at the goal w1 is largest
        (1.0, 1.0, (0.55, 0.35, 0.10)),
        (0.5, 0.5, (0.475, 0.275, 0.25)),
    ],
)
def test_adaptive_weights_by_hand(density, proximity, expected):
    w = R.reward_weights(ADAPTIVE, jnp.array(density), jnp.array(proximity))
    np.testing.assert_allclose(np.asarray(w), expected, atol=1e-6)


def test_density_and_proximity():
    ranges = jnp.array([0.5, 0.9, 1.0, 3.5, 2.0, 0.2, 3.5, 3.5])
    assert float(R.obstacle_density(ADAPTIVE, ranges)) == pytest.approx(3 / 8)
    assert float(R.goal_proximity(ADAPTIVE, jnp.array(0.0))) == 1.0
    assert float(R.goal_proximity(ADAPTIVE, jnp.array(0.75))) == pytest.approx(0.5)
    assert float(R.goal_proximity(ADAPTIVE, jnp.array(5.0))) == 0.0


def test_adaptive_weights_sum_to_one_and_vmap():
    key_d, key_p = jax.random.split(jax.random.key(0))
    density = jax.random.uniform(key_d, (1000,))
    proximity = jax.random.uniform(key_p, (1000,))
    w = jax.vmap(lambda d, p: R.reward_weights(ADAPTIVE, d, p))(density, proximity)
    np.testing.assert_allclose(np.asarray(w.sum(-1)), 1.0, atol=1e-6)
    assert float(w.min()) >= 0.0
    # w2 rises with density, w1 with proximity
    assert np.corrcoef(np.asarray(density), np.asarray(w[:, 1]))[0, 1] > 0.99
    assert np.corrcoef(np.asarray(proximity), np.asarray(w[:, 0]))[0, 1] > 0.99


def test_names_come_from_one_declaration():
    """The reward's terms, the weights and the episode statistics that the env, the
    auto-reset wrapper, the rollout and the evaluator log are the declared ones."""
    import envs
    from adasac_jax import rollout
    from adasac_jax.evaluation import EVAL_KEYS
    from envs.nav_env import METRICS, OUTCOMES
    from envs.wrappers import EPISODE_KEYS

    assert tuple(terms(FIXED, d_obs=1.2)) == R.TERMS
    env = envs.AutoReset(envs.make("empty"))
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    stepped = jax.eval_shape(env.step, state, jnp.zeros(2))
    episode = {f"episode/{k}" for k in EPISODE_KEYS}
    assert set(stepped.metrics) == set(METRICS) | episode == set(state.metrics)
    assert set(EVAL_KEYS) == set(EPISODE_KEYS) and set(OUTCOMES) < set(EPISODE_KEYS)
    stats = jax.eval_shape(rollout.step_statistics, stepped)
    assert {k for k in stats if k.startswith("weight/")} == set(R.WEIGHT_KEYS)
