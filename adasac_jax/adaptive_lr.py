"""The paper's loss-ratio policy learning rate (section 3.2), with the guards it needs.

Paper: eta_t = eta_0 * (1 - (L_pre - L_cur) / L_pre), which is eta_0 * L_cur / L_pre.

Two pitfalls, and what we do about them:

1. Multiplying the loss by eta_t (as the paper's loss formula literally reads) changes nothing
   under Adam, whose update is invariant to the scale of the loss. So the multiplier sets the
   optimiser's step size instead: the actor optimiser is wrapped in `optax.inject_hyperparams`
   and its `learning_rate` is rewritten in the optimiser state (no recompile).
2. SAC's policy loss E[beta log pi - Q] is usually negative and may cross zero, so the raw
   ratio can explode (|L_pre| ~ 0) or turn negative (sign change), which would reverse the
   gradient step. The guard:
   - losses are optionally smoothed by an exponential moving average (`smoothing`);
   - if |L_pre| < `eps` or L_pre and L_cur have different signs, the multiplier is 1;
   - otherwise it is L_cur / L_pre (equal to |L_cur| / |L_pre| since the signs agree),
     clipped to [`min_multiplier`, `max_multiplier`].
   For negative losses a loss that grows more negative (the policy improving) gives a
   multiplier above 1, and one that shrinks toward zero gives one below 1.

"Iteration" is one training iteration (a jitted call of many env and gradient steps); L is the
mean actor loss over that iteration's gradient updates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class AdaptiveLRState:
    prev_loss: jax.Array
    """Smoothed policy loss of the previous iteration (NaN before the first)."""
    multiplier: jax.Array
    """eta_t / eta_0 in use for the current iteration."""


@struct.dataclass
class AdaptiveLRConfig:
    min_multiplier: float = 0.5
    max_multiplier: float = 2.0
    eps: float = 1e-3
    smoothing: float = 0.0
    """EMA weight of the previous smoothed loss (0 uses the raw iteration mean)."""


def adaptive_lr_init() -> AdaptiveLRState:
    # float32, not Python floats: a weakly typed leaf becomes strong after the first update,
    # and the changed input type would compile train_iteration a second time.
    nan = jnp.array(jnp.nan, jnp.float32)
    return AdaptiveLRState(prev_loss=nan, multiplier=jnp.ones((), jnp.float32))


def loss_ratio_multiplier(cfg: AdaptiveLRConfig, prev: jax.Array, cur: jax.Array) -> jax.Array:
    """The guarded 1 - (L_pre - L_cur) / L_pre."""
    safe_prev = jnp.where(jnp.abs(prev) < cfg.eps, 1.0, prev)
    raw = 1.0 - (safe_prev - cur) / safe_prev
    usable = (jnp.abs(prev) >= cfg.eps) & (jnp.sign(prev) == jnp.sign(cur)) & jnp.isfinite(prev)
    return jnp.where(usable, jnp.clip(raw, cfg.min_multiplier, cfg.max_multiplier), 1.0)


def adaptive_lr_update(
    cfg: AdaptiveLRConfig, state: AdaptiveLRState, iteration_loss: jax.Array
) -> AdaptiveLRState:
    """Feeds one iteration's mean policy loss; returns the multiplier for the next iteration."""
    first = jnp.isnan(state.prev_loss)
    smoothed = jnp.where(
        first,
        iteration_loss,
        cfg.smoothing * state.prev_loss + (1 - cfg.smoothing) * iteration_loss,
    )
    multiplier = jnp.where(first, 1.0, loss_ratio_multiplier(cfg, state.prev_loss, smoothed))
    return AdaptiveLRState(prev_loss=smoothed, multiplier=multiplier)
