"""Pure losses and targets of SAC, Q-learning and PPO, tested against hand-computed values."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def soft_td_target(
    reward: jax.Array,
    terminated: jax.Array,
    next_q_min: jax.Array,
    next_log_prob: jax.Array,
    gamma: jax.Array,
    alpha: jax.Array,
) -> jax.Array:
    """y = r + gamma * (1 - terminated) * (min Q_target(s', a') - alpha * log pi(a'|s')).

    Truncation (time limit) is not termination: the target bootstraps through it.
    """
    soft_value = next_q_min - alpha * next_log_prob
    return reward + gamma * (1.0 - terminated.astype(reward.dtype)) * soft_value


def critic_loss(q_pred: jax.Array, target: jax.Array) -> jax.Array:
    """Mean over the twin heads of 0.5 * (Q - y)^2 (`q_pred` has shape (2, batch))."""
    return 0.5 * jnp.mean(jnp.square(q_pred - jax.lax.stop_gradient(target)[None]), axis=-1).sum()


def actor_loss(q_min: jax.Array, log_prob: jax.Array, alpha: jax.Array) -> jax.Array:
    """E[alpha * log pi(a|s) - min Q(s, a)] with a ~ pi (reparameterised)."""
    return jnp.mean(alpha * log_prob - q_min)


def temperature_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """E[-log_alpha * (log pi + target_entropy)]: raises alpha when entropy is below target."""
    return -jnp.mean(log_alpha * jax.lax.stop_gradient(log_prob + target_entropy))


def polyak(target, online, tau: jax.Array):
    """target <- (1 - tau) * target + tau * online, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


# -- Q-learning --------------------------------------------------------------------------------


def q_learning_target(
    reward: jax.Array, terminated: jax.Array, next_q: jax.Array, gamma: jax.Array
) -> jax.Array:
    """y = r + gamma * (1 - terminated) * max_a' Q_target(s', a') (`next_q`: (batch, actions)).

    Minimising 0.5 * (Q(s, a) - y)^2 by gradient descent is the paper's update
    Q(s, a) <- Q(s, a) + alpha * [r + gamma * max_a' Q(s', a') - Q(s, a)] for a network.
    """
    return reward + gamma * (1.0 - terminated.astype(reward.dtype)) * next_q.max(-1)


def td_loss(q_taken: jax.Array, target: jax.Array) -> jax.Array:
    """Mean 0.5 * (Q(s, a) - y)^2, with the target held fixed."""
    return 0.5 * jnp.mean(jnp.square(q_taken - jax.lax.stop_gradient(target)))


# -- PPO ---------------------------------------------------------------------------------------


def gae(
    reward: jax.Array,
    value: jax.Array,
    next_value: jax.Array,
    terminated: jax.Array,
    done: jax.Array,
    gamma: jax.Array,
    gae_lambda: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates and returns by a reverse scan over time (axis 0).

    `next_value[t]` is V of the observation after step t (the terminal one when the episode
    ended there), so a truncated step still bootstraps; a terminated one does not. `done`
    (terminated or truncated) cuts the recursion at episode ends:
        delta_t = r_t + gamma * (1 - terminated_t) * next_value_t - value_t
        A_t = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
    Returns (advantages, value targets = advantages + value).
    """
    delta = reward + gamma * (1.0 - terminated.astype(reward.dtype)) * next_value - value
    carry_on = gamma * gae_lambda * (1.0 - done.astype(reward.dtype))

    def back(next_advantage, x):
        delta_t, carry_t = x
        advantage = delta_t + carry_t * next_advantage
        return advantage, advantage

    _, advantage = jax.lax.scan(back, jnp.zeros_like(delta[0]), (delta, carry_on), reverse=True)
    return advantage, advantage + value


def clipped_surrogate(
    log_prob: jax.Array, old_log_prob: jax.Array, advantage: jax.Array, clip_eps: jax.Array
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's policy loss -E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)], rho = pi / pi_old."""
    log_ratio = log_prob - old_log_prob
    ratio = jnp.exp(log_ratio)
    unclipped = ratio * advantage
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantage
    stats = {
        "approx_kl": jnp.mean(ratio - 1.0 - log_ratio),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)),
    }
    return -jnp.mean(jnp.minimum(unclipped, clipped)), stats


def value_loss(
    value: jax.Array, old_value: jax.Array, target: jax.Array, clip_eps: jax.Array | None
) -> jax.Array:
    """0.5 * E[(V - target)^2]; with `clip_eps`, the pessimistic max over V clipped to within
    clip_eps of the value the rollout saw (PPO's optional value clipping)."""
    loss = jnp.square(value - target)
    if clip_eps is not None:
        clipped = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
        loss = jnp.maximum(loss, jnp.square(clipped - target))
    return 0.5 * jnp.mean(loss)
