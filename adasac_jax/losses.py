"""Pure SAC losses and the target update, tested against hand-computed values."""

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
