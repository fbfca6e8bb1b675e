"""A replay buffer on the device: pure functions over a pytree (flashbax's item-buffer idea,
laid out as (time, env) like its trajectory buffer with `add_batch_size = num_envs`).

Every leaf has leading axes (rows, num_envs): one batched env step fills one row at the cursor
(a dynamic-update-slice, never a roll of the whole buffer); the oldest row is overwritten
once the buffer is full. Donate the buffer state in the jitted step so it is updated in place.
The env axis is the one data parallelism splits (adasac_jax/parallel.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from adasac_jax.parallel import ONE_DEVICE, Shards, keys_for


@struct.dataclass
class Transition:
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    """Observation after the action: the terminal one when the episode ended there."""
    terminated: jax.Array
    """Episode ended in an absorbing state (collision or goal): no bootstrap."""
    truncated: jax.Array
    """Episode cut by the time limit: the target still bootstraps from next_obs."""


@struct.dataclass
class BufferState:
    data: Transition
    """Every leaf has leading axes (rows, envs)."""
    cursor: jax.Array
    """The row the next batch is written to."""
    size: jax.Array
    """Rows filled so far (at most `rows`)."""

    @property
    def rows(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]

    @property
    def envs(self) -> int:
        """Env columns held here (this device's share under data parallelism)."""
        return jax.tree.leaves(self.data)[0].shape[1]


def buffer_rows(capacity: int, num_envs: int) -> int:
    """Rows of a buffer of `capacity` transitions over `num_envs` envs (rounded down)."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be positive, got {capacity}")
    if capacity < num_envs:
        raise ValueError(f"buffer capacity {capacity} is smaller than num_envs={num_envs}")
    return capacity // num_envs


def buffer_init(capacity: int, num_envs: int, example: Transition) -> BufferState:
    """An empty buffer of `capacity // num_envs` rows of `num_envs` transitions shaped like
    `example` (one transition)."""
    rows = buffer_rows(capacity, num_envs)
    data = jax.tree.map(
        lambda x: jnp.zeros((rows, num_envs, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return BufferState(data=data, cursor=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def buffer_add(state: BufferState, batch: Transition) -> BufferState:
    """Writes one batched env step (leading axis = the buffer's envs) at the cursor row."""
    n = jax.tree.leaves(batch)[0].shape[0]
    if n != state.envs:
        raise ValueError(f"a batch of {n} transitions does not fit rows of {state.envs} envs")
    data = jax.tree.map(lambda buf, x: buf.at[state.cursor].set(x), state.data, batch)
    return BufferState(
        data=data,
        cursor=(state.cursor + 1) % state.rows,
        size=jnp.minimum(state.size + 1, state.rows),
    )


def buffer_sample(
    state: BufferState, key: jax.Array, batch_size: int, shards: Shards = ONE_DEVICE
) -> Transition:
    """`batch_size` stored transitions (with replacement), stratified over envs.

    Batch row j draws its env uniformly from the j-th of `batch_size` equal slices of the
    envs (a single env when there are fewer envs than rows) and its time uniformly over the
    filled rows. Every column fills at the same rate, so each stored transition is equally
    likely, as with uniform sampling, and the draw of row j (keyed by j) is the same on any
    number of devices: with data parallelism each device samples its `batch_size / D` rows
    from its own columns.
    """
    local_batch = shards.local(batch_size, "batch_size")
    total_envs = state.envs * shards.count
    if batch_size * total_envs >= 2**31:  # the int32 row arithmetic below
        raise ValueError(f"batch_size * num_envs = {batch_size * total_envs} must be < 2**31")
    rows = shards.rows(local_batch)
    first = rows * total_envs // batch_size
    stop = jnp.maximum((rows + 1) * total_envs // batch_size, first + 1)

    def draw(key, first, stop):
        k_env, k_time = jax.random.split(key)
        env = jax.random.randint(k_env, (), first, stop)
        return env, jax.random.randint(k_time, (), 0, jnp.maximum(state.size, 1))

    keys = keys_for(key, rows)
    env, time = jax.vmap(draw)(keys, first, stop)
    column = env - shards.index() * state.envs
    return jax.tree.map(lambda buf: buf[time, column], state.data)
