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

Two readings of the formula (`mode`):
- "paper": eta_t = eta_0 * L_cur / L_pre, as written: the multiplier is the last ratio alone.
- "compounding": eta_t = eta_{t-1} * L_cur / L_pre: ratios multiply up over time (the
  product clipped to the same range), so a steady trend moves the rate far from eta_0.

L is the mean actor loss over a window of `window` gradient updates (SACConfig.lr_window,
train.py --lr-window): the ratio is taken once per window, independent of how many env steps
a training iteration holds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

LR_MODES = ("paper", "compounding")


@struct.dataclass
class AdaptiveLRState:
    prev_loss: jax.Array
    """Smoothed policy loss of the previous window (NaN before the first)."""
    multiplier: jax.Array
    """eta_t / eta_0 in use now."""
    loss_sum: jax.Array
    """Sum of the actor losses of the current window's updates so far."""
    count: jax.Array
    """Gradient updates in the current window so far."""
    ratios: jax.Array
    """Ratios taken since the start of training (windows completed after the first)."""
    clipped: jax.Array
    """Of those, how many were clipped to [min_multiplier, max_multiplier]."""
    forced: jax.Array
    """Of those, how many were unusable (|L_pre| < eps or a sign change) and gave 1."""


@struct.dataclass
class AdaptiveLRConfig:
    min_multiplier: float = 0.5
    max_multiplier: float = 2.0
    eps: float = 1e-3
    smoothing: float = 0.0
    """EMA weight of the previous smoothed loss (0 uses the raw window mean)."""
    mode: str = struct.field(pytree_node=False, default="paper")
    """"paper" or "compounding" (see the module docstring)."""


def adaptive_lr_init() -> AdaptiveLRState:
    # float32 / int32 arrays, not Python numbers: a weakly typed leaf becomes strong after the
    # first update, and the changed input type would compile train_iteration a second time.
    zero = jnp.zeros((), jnp.int32)
    return AdaptiveLRState(
        prev_loss=jnp.array(jnp.nan, jnp.float32),
        multiplier=jnp.ones((), jnp.float32),
        loss_sum=jnp.zeros((), jnp.float32),
        count=zero,
        ratios=zero,
        clipped=zero,
        forced=zero,
    )


def loss_ratio(cfg: AdaptiveLRConfig, prev: jax.Array, cur: jax.Array):
    """(guarded ratio 1 - (L_pre - L_cur) / L_pre clipped to the range, clipped?, forced?)."""
    safe_prev = jnp.where(jnp.abs(prev) < cfg.eps, 1.0, prev)
    raw = 1.0 - (safe_prev - cur) / safe_prev
    usable = (jnp.abs(prev) >= cfg.eps) & (jnp.sign(prev) == jnp.sign(cur)) & jnp.isfinite(prev)
    clipped = usable & ((raw < cfg.min_multiplier) | (raw > cfg.max_multiplier))
    ratio = jnp.where(usable, jnp.clip(raw, cfg.min_multiplier, cfg.max_multiplier), 1.0)
    return ratio, clipped, ~usable


def loss_ratio_multiplier(cfg: AdaptiveLRConfig, prev: jax.Array, cur: jax.Array) -> jax.Array:
    """The guarded 1 - (L_pre - L_cur) / L_pre."""
    return loss_ratio(cfg, prev, cur)[0]


def adaptive_lr_update(
    cfg: AdaptiveLRConfig, state: AdaptiveLRState, window_loss: jax.Array
) -> AdaptiveLRState:
    """Feeds one window's mean policy loss; returns the state with the next multiplier."""
    first = jnp.isnan(state.prev_loss)
    smoothed = jnp.where(
        first,
        window_loss,
        cfg.smoothing * state.prev_loss + (1 - cfg.smoothing) * window_loss,
    )
    ratio, clipped, forced = loss_ratio(cfg, state.prev_loss, smoothed)
    if cfg.mode == "compounding":
        product = state.multiplier * ratio
        clipped = clipped | (product < cfg.min_multiplier) | (product > cfg.max_multiplier)
        ratio = jnp.clip(product, cfg.min_multiplier, cfg.max_multiplier)
    counted = (~first).astype(jnp.int32)
    return state.replace(
        prev_loss=smoothed,
        multiplier=jnp.where(first, state.multiplier, ratio),
        ratios=state.ratios + counted,
        clipped=state.clipped + counted * clipped.astype(jnp.int32),
        forced=state.forced + counted * forced.astype(jnp.int32),
    )


def adaptive_lr_observe(
    cfg: AdaptiveLRConfig, state: AdaptiveLRState, losses: jax.Array, window: int
) -> AdaptiveLRState:
    """Adds the actor losses of one env step's updates to the window; when the window holds
    `window` updates, takes the ratio and starts a new window."""
    loss_sum = state.loss_sum + losses.sum()
    count = state.count + losses.size
    full = count >= window
    updated = adaptive_lr_update(cfg, state, loss_sum / count)
    restart = updated.replace(loss_sum=jnp.zeros_like(loss_sum), count=jnp.zeros_like(count))
    waiting = state.replace(loss_sum=loss_sum, count=count)
    return jax.tree.map(lambda a, b: jnp.where(full, a, b), restart, waiting)
