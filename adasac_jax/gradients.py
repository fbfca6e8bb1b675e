"""The one gradient-update helper every algorithm uses."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import optax


def gradient_step(
    loss_fn: Callable[..., tuple[jax.Array, Any]],
    params,
    opt_state,
    optimizer: optax.GradientTransformation,
    *args,
):
    """One optimiser step on `loss_fn(params, *args) -> (loss, aux)`.

    Returns (loss, aux, new_params, new_opt_state).
    """
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return loss, aux, optax.apply_updates(params, updates), opt_state
