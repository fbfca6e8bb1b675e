"""Flax (linen) networks shared by every algorithm: one MLP torso, then task heads."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0

ACTIVATIONS = {"relu": nn.relu, "swish": nn.swish, "tanh": nn.tanh, "elu": nn.elu}
"""Hidden-layer activations by name (swish is SiLU, x * sigmoid(x): Brax PPO's default)."""


class MLP(nn.Module):
    """Dense layers with `activation` between them (none after the last)."""

    sizes: Sequence[int]
    activate_final: bool = False
    activation: str = "relu"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, size in enumerate(self.sizes):
            x = nn.Dense(size, kernel_init=nn.initializers.lecun_uniform())(x)
            if i < len(self.sizes) - 1 or self.activate_final:
                x = ACTIVATIONS[self.activation](x)
        return x


class GaussianActor(nn.Module):
    """Mean and log standard deviation of a diagonal Gaussian (squashed by tanh outside)."""

    hidden: Sequence[int]
    action_size: int
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = MLP(self.hidden, activate_final=True, activation=self.activation)(obs)
        mean = nn.Dense(self.action_size)(x)
        log_std = nn.Dense(self.action_size)(x)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class TwinCritic(nn.Module):
    """Two independent Q(s, a) heads; returns shape (2, ...)."""

    hidden: Sequence[int]
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        q1 = MLP((*self.hidden, 1), activation=self.activation)(x)[..., 0]
        q2 = MLP((*self.hidden, 1), activation=self.activation)(x)[..., 0]
        return jnp.stack([q1, q2])


class ValueNetwork(nn.Module):
    """State value V(s) (PPO's critic)."""

    hidden: Sequence[int]
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP((*self.hidden, 1), activation=self.activation)(obs)[..., 0]


class QNetwork(nn.Module):
    """Q(s, a) of every discrete action; returns shape (..., num_actions)."""

    hidden: Sequence[int]
    num_actions: int
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP((*self.hidden, self.num_actions), activation=self.activation)(obs)


def tanh_gaussian_sample(
    mean: jax.Array, log_std: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A tanh-squashed Gaussian sample and its log-probability (with the tanh correction).

    log pi(a) = log N(u; mean, std) - sum log(1 - tanh(u)^2), computed in the stable form
    log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)).
    """
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)
    return jnp.tanh(u), tanh_gaussian_log_prob(mean, log_std, u)


def tanh_gaussian_log_prob(mean: jax.Array, log_std: jax.Array, u: jax.Array) -> jax.Array:
    """log-probability of tanh(u) when u ~ N(mean, exp(log_std)^2), summed over the last axis."""
    gauss = -0.5 * jnp.square((u - mean) / jnp.exp(log_std)) - log_std - 0.5 * jnp.log(2 * jnp.pi)
    correction = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(gauss - correction, axis=-1)


def tanh_gaussian_entropy(mean: jax.Array, log_std: jax.Array, key: jax.Array) -> jax.Array:
    """One-sample estimate of the entropy of tanh(u), u ~ N(mean, std^2), per batch row.

    H[tanh(u)] = H[u] + E[sum log(1 - tanh(u)^2)]: the Gaussian entropy in closed form plus
    the log-Jacobian at a reparameterised sample (so it has a gradient), as brax's PPO does.
    """
    gauss = jnp.sum(log_std + 0.5 * (1.0 + jnp.log(2 * jnp.pi)), axis=-1)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return gauss + jnp.sum(log_det, axis=-1)
