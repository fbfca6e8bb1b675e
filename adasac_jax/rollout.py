"""What every algorithm shares around the env: counters, episode statistics, finiteness."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from adasac_jax.parallel import ONE_DEVICE, Shards
from envs.reward import WEIGHT_KEYS
from envs.wrappers import EPISODE_KEYS


@struct.dataclass
class Counters:
    iteration: jax.Array
    env_steps: jax.Array
    grad_steps: jax.Array
    episodes: jax.Array


def counters_init() -> Counters:
    zero = jnp.zeros((), jnp.int32)
    return Counters(iteration=zero, env_steps=zero, grad_steps=zero, episodes=zero)


def step_statistics(env_state) -> dict[str, jax.Array]:
    """Sums over the batch of one env step: finished episodes and their statistics, weights."""
    done = env_state.done.astype(jnp.float32)
    out = {"episodes": done.sum()}
    for key in EPISODE_KEYS:
        out[f"episode_sum/{key}"] = jnp.sum(env_state.metrics.get(f"episode/{key}", 0.0 * done))
    for key in WEIGHT_KEYS:
        if key in env_state.metrics:
            out[key] = jnp.mean(env_state.metrics[key])
    return out


def summarise_steps(
    stats: dict[str, jax.Array], shards: Shards = ONE_DEVICE
) -> dict[str, jax.Array]:
    """Turns stacked `step_statistics` (leading axis = steps) into iteration metrics, over
    every device's envs.

    Episode means are over the episodes that finished this iteration (NaN if none did).
    """
    sums = shards.sum({k: v.sum() for k, v in stats.items() if k not in WEIGHT_KEYS})
    episodes = sums["episodes"]
    out = {"episodes_finished": episodes}
    for key in EPISODE_KEYS:
        total = sums[f"episode_sum/{key}"]
        out[f"episode/{key}"] = jnp.where(episodes > 0, total / jnp.maximum(episodes, 1), jnp.nan)
    for key in WEIGHT_KEYS:
        if key in stats:
            out[key] = shards.mean(stats[key].mean())
    return out


def all_finite(tree) -> jax.Array:
    leaves = [
        jnp.all(jnp.isfinite(x))
        for x in jax.tree.leaves(tree)
        if jnp.issubdtype(x.dtype, jnp.floating)
    ]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)
