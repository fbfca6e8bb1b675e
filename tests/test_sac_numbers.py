"""SAC losses, targets, the tanh log-prob, the buffer and the adaptive learning rate, by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from adasac_jax import losses
from adasac_jax.adaptive_lr import (
    AdaptiveLRConfig,
    adaptive_lr_init,
    adaptive_lr_update,
    loss_ratio_multiplier,
)
from adasac_jax.buffer import Transition, buffer_add, buffer_init, buffer_sample
from adasac_jax.networks import tanh_gaussian_log_prob, tanh_gaussian_sample
from adasac_jax.normalizer import stats_init, stats_update


def test_td_target_terminated_vs_truncated():
    reward = jnp.array([1.0, 1.0, 1.0])
    terminated = jnp.array([False, True, False])  # the third is a truncation: still bootstraps
    next_q = jnp.array([2.0, 2.0, 2.0])
    log_prob = jnp.array([-1.0, -1.0, -1.0])
    y = losses.soft_td_target(reward, terminated, next_q, log_prob, jnp.array(0.9), jnp.array(0.2))
    # 1 + 0.9 * (2 - 0.2 * -1) = 2.98; terminated: just r
    np.testing.assert_allclose(np.asarray(y), [2.98, 1.0, 2.98], rtol=1e-6)


def test_critic_actor_temperature_losses():
    q = jnp.array([[1.0, 2.0], [3.0, 0.0]])
    target = jnp.array([2.0, 2.0])
    # head 1: 0.5 * mean(1, 0) = 0.25; head 2: 0.5 * mean(1, 4) = 1.25
    assert float(losses.critic_loss(q, target)) == pytest.approx(1.5)
    assert float(
        losses.actor_loss(jnp.array([1.0, 3.0]), jnp.array([-1.0, 0.0]), 0.5)
    ) == pytest.approx((0.5 * -1 - 1 + 0.5 * 0 - 3) / 2)
    log_alpha = jnp.log(0.2)
    # -log_alpha * mean(log_prob + target_entropy) = -log(0.2) * mean(-3, -4)
    value = losses.temperature_loss(log_alpha, jnp.array([-1.0, -2.0]), -2.0)
    assert float(value) == pytest.approx(-np.log(0.2) * -3.5)
    # entropy 1.5 is above the target -2, so gradient descent must lower alpha: grad > 0
    grad = jax.grad(losses.temperature_loss)(log_alpha, jnp.array([-1.0, -2.0]), -2.0)
    assert float(grad) == pytest.approx(3.5)


def test_polyak():
    out = losses.polyak({"w": jnp.array([0.0, 10.0])}, {"w": jnp.array([1.0, 0.0])}, jnp.array(0.1))
    np.testing.assert_allclose(np.asarray(out["w"]), [0.1, 9.0])


def test_tanh_log_prob_matches_change_of_variables():
    mean, log_std = jnp.array([0.3, -0.5]), jnp.array([-0.2, 0.1])
    u = jnp.array([0.7, -1.9])
    std = np.exp(np.asarray(log_std))
    gauss = (
        -0.5 * ((np.asarray(u) - np.asarray(mean)) / std) ** 2
        - np.log(std)
        - 0.5 * np.log(2 * np.pi)
    )
    expected = np.sum(gauss - np.log(1 - np.tanh(np.asarray(u)) ** 2))
    assert float(tanh_gaussian_log_prob(mean, log_std, u)) == pytest.approx(expected, rel=1e-5)
    # a sample's log-prob is that of its pre-tanh value
    action, log_prob = tanh_gaussian_sample(mean, log_std, jax.random.PRNGKey(0))
    assert np.all(np.abs(np.asarray(action)) < 1)
    assert np.isfinite(float(log_prob))


def test_buffer_circular_insert_and_sample():
    example = Transition(
        obs=jnp.zeros(2), action=jnp.zeros(1), reward=jnp.zeros(()), next_obs=jnp.zeros(2),
        terminated=jnp.zeros((), bool), truncated=jnp.zeros((), bool),
    )  # fmt: skip
    state = buffer_init(7, 2, example)  # 3 rows of 2 envs (capacity rounded down to 6)
    assert (state.rows, state.envs) == (3, 2)

    def step(t):  # one batched env step: env e's transition carries the value 10 t + e
        r = jnp.asarray([10.0 * t, 10.0 * t + 1])
        return Transition(
            obs=jnp.stack([r, r], -1), action=r[:, None], reward=r, next_obs=jnp.stack([r, r], -1),
            terminated=r > 1000, truncated=r < 0,
        )  # fmt: skip

    add = jax.jit(buffer_add, donate_argnums=0)
    state = add(state, step(0))
    state = add(state, step(1))
    assert int(state.size) == 2 and int(state.cursor) == 2
    state = add(state, step(2))
    state = add(state, step(3))  # wraps: row 0 now holds step 3
    assert int(state.size) == 3 and int(state.cursor) == 1
    np.testing.assert_array_equal(np.asarray(state.data.reward), [[30, 31], [10, 11], [20, 21]])
    sample = buffer_sample(state, jax.random.PRNGKey(0), 3000)
    values, counts = np.unique(np.asarray(sample.reward), return_counts=True)
    np.testing.assert_array_equal(values, [10, 11, 20, 21, 30, 31])
    # every stored transition equally likely: 500 expected each, binomial sd about 20
    assert np.all(np.abs(counts - 500) < 100), counts
    # stratified: the first half of the batch rows come from env 0, the second from env 1
    env = np.asarray(sample.reward) % 10
    assert np.all(env[:1500] == 0) and np.all(env[1500:] == 1)
    np.testing.assert_array_equal(np.asarray(sample.obs[:, 0]), np.asarray(sample.reward))
    with pytest.raises(ValueError, match="capacity"):
        buffer_init(0, 2, example)
    with pytest.raises(ValueError, match="smaller than num_envs=2"):
        buffer_init(1, 2, example)
    with pytest.raises(ValueError, match="does not fit rows of 2 envs"):
        buffer_add(state, jax.tree.map(lambda x: x[:1], step(4)))


def test_running_stats_match_numpy():
    data = np.random.default_rng(0).normal(3.0, 2.0, size=(300, 4)).astype(np.float32)
    stats = stats_init(4)
    for chunk in np.split(data, 6):
        stats = stats_update(stats, jnp.asarray(chunk))
    np.testing.assert_allclose(np.asarray(stats.mean), data.mean(0), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(stats.var), data.var(0), rtol=1e-3)


CFG = AdaptiveLRConfig(min_multiplier=0.5, max_multiplier=2.0, eps=1e-3)


@pytest.mark.parametrize(
    "prev, cur, expected, case",
    [
        (2.0, 1.5, 0.75, "positive loss decreasing: 1 - (2 - 1.5) / 2"),
        (1.0, 1.5, 1.5, "positive loss increasing"),
        (-10.0, -12.0, 1.2, "negative loss growing more negative: 1 - (-10 + 12) / -10"),
        (-10.0, -8.0, 0.8, "negative loss shrinking toward zero"),
        (1.0, 5.0, 2.0, "explosion clipped to max"),
        (4.0, 0.1, 0.5, "collapse clipped to min"),
        (1e-5, 1.0, 1.0, "near-zero previous loss: neutral"),
        (-0.5, 0.5, 1.0, "sign change: neutral instead of a reversed step"),
    ],
)
def test_loss_ratio_multiplier_cases(prev, cur, expected, case):
    value = float(loss_ratio_multiplier(CFG, jnp.array(prev), jnp.array(cur)))
    assert value == pytest.approx(expected, rel=1e-6), case


def test_adaptive_lr_state_first_iteration_and_smoothing():
    state = adaptive_lr_init()
    state = adaptive_lr_update(CFG, state, jnp.array(-4.0))
    assert float(state.multiplier) == 1.0 and float(state.prev_loss) == -4.0
    state = adaptive_lr_update(CFG, state, jnp.array(-5.0))
    assert float(state.multiplier) == pytest.approx(1.25)
    smooth = AdaptiveLRConfig(smoothing=0.5)
    s = adaptive_lr_update(smooth, adaptive_lr_init(), jnp.array(-4.0))
    s = adaptive_lr_update(smooth, s, jnp.array(-6.0))  # smoothed -5: ratio 1.25
    assert float(s.multiplier) == pytest.approx(1.25) and float(s.prev_loss) == pytest.approx(-5.0)


def test_scaling_the_loss_does_not_change_adam_but_the_step_size_does():
    """Why the multiplier sets the learning rate: Adam ignores a scaled loss."""
    params = jnp.array([1.0, -2.0])
    loss = lambda p, scale: scale * jnp.sum(jnp.square(p - 3.0))
    opt = optax.inject_hyperparams(optax.adam)(learning_rate=0.1)

    def one_step(scale, lr_multiplier):
        state = opt.init(params)
        state.hyperparams["learning_rate"] = 0.1 * lr_multiplier
        updates, _ = opt.update(jax.grad(loss)(params, scale), state, params)
        return np.asarray(updates)

    base = one_step(1.0, 1.0)
    np.testing.assert_allclose(one_step(0.25, 1.0), base, rtol=1e-5)  # loss x 0.25: same step
    np.testing.assert_allclose(one_step(1.0, 0.25), 0.25 * base, rtol=1e-5)  # lr x 0.25: 1/4 step
