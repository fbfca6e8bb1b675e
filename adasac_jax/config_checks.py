"""The checks every algorithm config's `validate` shares: one clear ValueError naming the value."""

from __future__ import annotations

import math

from adasac_jax.networks import ACTIVATIONS


def positive(cfg, *keys: str) -> None:
    """Counts that must be at least 1."""
    for key in keys:
        if getattr(cfg, key) < 1:
            raise ValueError(f"{key} must be positive, got {getattr(cfg, key)}")


def greater_than_zero(cfg, *keys: str) -> None:
    """Rates and coefficients that must be strictly positive and finite."""
    for key in keys:
        value = getattr(cfg, key)
        if not 0 < value < math.inf:
            raise ValueError(f"{key} must be > 0 and finite, got {value}")


def non_negative(cfg, *keys: str) -> None:
    for key in keys:
        if getattr(cfg, key) < 0:
            raise ValueError(f"{key} must be non-negative, got {getattr(cfg, key)}")


def in_unit_interval(cfg, *keys: str) -> None:
    """Values in [0, 1] (discounts, lambdas, probabilities)."""
    for key in keys:
        if not 0 <= getattr(cfg, key) <= 1:
            raise ValueError(f"{key} must be in [0, 1], got {getattr(cfg, key)}")


def network(cfg) -> None:
    """The hidden sizes and the activation name."""
    if any(h < 1 for h in cfg.hidden) or not cfg.hidden:
        raise ValueError(f"hidden sizes must be positive, got {cfg.hidden}")
    if cfg.activation not in ACTIVATIONS:
        raise ValueError(
            f"unknown activation {cfg.activation!r}; choose one of {', '.join(ACTIVATIONS)}"
        )


def replay(cfg) -> None:
    """Off-policy fields: learning_starts, the Polyak tau, and what must fit the buffer."""
    non_negative(cfg, "learning_starts")
    if cfg.tau > 1:
        raise ValueError(f"tau must be in (0, 1], got {cfg.tau}")
    for key in ("batch_size", "num_envs"):
        if getattr(cfg, key) > cfg.buffer_size:
            raise ValueError(
                f"{key}={getattr(cfg, key)} is larger than buffer_size={cfg.buffer_size}"
            )
