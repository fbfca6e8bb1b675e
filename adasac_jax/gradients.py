"""The one gradient-update helper every algorithm uses."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import optax

from adasac_jax.parallel import ONE_DEVICE, Shards


def gradient_step(
    loss_fn: Callable[..., tuple[jax.Array, Any]],
    params,
    opt_state,
    optimizer: optax.GradientTransformation,
    *args,
    shards: Shards = ONE_DEVICE,
):
    """One optimiser step on `loss_fn(params, *args) -> (loss, aux)`.

    Under data parallelism the loss is this device's share of a mean over the global batch:
    the gradient and the loss are averaged over devices (`lax.pmean`) before the update, so
    every device applies the same one. Returns (loss, aux, new_params, new_opt_state); aux
    stays this device's.
    """
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    loss, grads = shards.mean((loss, grads))
    updates, opt_state = optimizer.update(grads, opt_state, params)
    return loss, aux, optax.apply_updates(params, updates), opt_state
