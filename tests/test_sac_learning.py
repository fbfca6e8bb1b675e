"""SAC must learn tiny pure-JAX probe tasks with known answers; the loop never re-traces."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from adasac_jax.probe_envs import ContinuousBandit, Reach1D
from adasac_jax.sac import SACConfig, make_sac

PROBE = dict(
    num_envs=16, batch_size=128, buffer_size=20_000, hidden=(64, 64), steps_per_iteration=50,
    learning_starts=512, grad_updates_per_step=2, gamma=0.9, actor_lr=1e-3, critic_lr=1e-3,
    alpha_lr=1e-3, init_alpha=0.1,
)  # fmt: skip


def train_probe(env, iterations, **overrides):
    sac = make_sac(SACConfig(**{**PROBE, **overrides}), envs.AutoReset(env))
    state = jax.jit(sac.prefill)(jax.jit(sac.init)(jax.random.PRNGKey(0)))
    iterate = jax.jit(sac.train_iteration, donate_argnums=0)
    for _ in range(iterations):
        state, metrics = iterate(state)
    return sac, state, metrics


@pytest.mark.parametrize("adaptive_lr", [False, True])
def test_bandit_optimal_action_and_value(adaptive_lr):
    env = ContinuousBandit(target=(0.5, -0.3))
    sac, state, metrics = train_probe(env, 25, adaptive_lr=adaptive_lr)
    obs = jnp.ones((1, 1))
    action = sac.policy(state.policy_params, obs, None, deterministic=True)[0]
    np.testing.assert_allclose(np.asarray(action), [0.5, -0.3], atol=0.1)
    # Q of the optimal action is its reward 1 (one-step episodes: no bootstrap)
    critic = make_q(sac, state)
    assert critic(obs, action[None]) == pytest.approx(1.0, abs=0.1)
    assert metrics["episode/return"] > 0.9
    if adaptive_lr:
        lr = float(metrics["actor_lr"])
        assert lr == pytest.approx(1e-3 * float(metrics["lr_multiplier"]), rel=1e-5)


def make_q(sac, state):
    from adasac_jax.networks import TwinCritic
    from adasac_jax.normalizer import normalize

    critic = TwinCritic(hidden=sac.config.hidden)

    def q(obs, action):
        x = normalize(state.obs_stats, obs)
        return float(critic.apply(state.critic_params, x, action).min(0)[0])

    return q


def test_reach_1d_policy_and_value():
    env = Reach1D()
    sac, state, metrics = train_probe(env, 60)
    obs = jnp.array([[0.0, 0.8], [-0.4, 1.2], [0.4, 0.4]])
    action = np.asarray(sac.policy(state.policy_params, obs, None, deterministic=True))
    assert np.all(action[:, 0] > 0.8)  # drive right at (nearly) full speed
    assert metrics["episode/success"] == 1.0
    # From x = 0.4 the goal (|x - 0.8| < 0.1) is 4 full steps away: rewards -0.1 x 3, then
    # +0.9; discounted by 0.9: -0.1 - 0.09 - 0.081 + 0.9 * 0.729 = 0.3851
    q = make_q(sac, state)(obs[2:], jnp.array([[1.0, 0.0]]))
    assert q == pytest.approx(0.3851, abs=0.15)


def test_train_iteration_traced_once():
    sac = make_sac(SACConfig(**{**PROBE, "hidden": (16,)}), envs.AutoReset(ContinuousBandit()))
    traces = []

    def counted(state):
        traces.append(1)
        return sac.train_iteration(state)

    iterate = jax.jit(counted, donate_argnums=0)
    state = jax.jit(sac.prefill)(jax.jit(sac.init)(jax.random.PRNGKey(0)))
    for _ in range(4):
        state, _ = iterate(state)
    assert len(traces) == 1
    assert int(state.counters.iteration) == 4


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"batch_size": 30_000}, "batch_size=30000 is larger than buffer_size=20000"),
        ({"num_envs": 0}, "num_envs must be positive"),
        ({"actor_lr": 0.0}, "actor_lr must be > 0"),
        ({"critic_lr": -1e-3}, "critic_lr must be > 0"),
        ({"gamma": 1.5}, "gamma"),
    ],
)
def test_bad_sac_config(overrides, message):
    with pytest.raises(ValueError, match=message):
        SACConfig(**{**PROBE, **overrides}).validate()
