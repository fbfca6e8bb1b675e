"""Running mean and variance of observations (parallel Welford merge), kept in the state."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from adasac_jax.parallel import ONE_DEVICE, Shards


@struct.dataclass
class RunningStats:
    mean: jax.Array
    var: jax.Array
    count: jax.Array


def stats_init(size: int) -> RunningStats:
    return RunningStats(mean=jnp.zeros(size), var=jnp.ones(size), count=jnp.zeros(()))


def stats_update(
    stats: RunningStats, batch: jax.Array, shards: Shards = ONE_DEVICE
) -> RunningStats:
    """Merges a batch (N, size) into the running statistics (Chan et al. parallel update).

    Under data parallelism `batch` is this device's share: the moments are those of every
    device's batch together, so the statistics stay identical across devices.
    """
    n = batch.shape[0] * shards.count
    batch_mean, batch_var = shards.moments(batch)
    total = stats.count + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.count + batch_var * n + jnp.square(delta) * stats.count * n / total
    return RunningStats(mean=mean, var=m2 / total, count=total)


def normalize(stats: RunningStats | None, obs: jax.Array, clip: float = 10.0) -> jax.Array:
    """(obs - mean) / std, clipped; the identity when `stats` is None (normalisation off)."""
    if stats is None:
        return obs
    return jnp.clip((obs - stats.mean) / jnp.sqrt(stats.var + 1e-8), -clip, clip)
