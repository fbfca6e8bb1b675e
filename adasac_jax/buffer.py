"""A replay buffer on the device: pure functions over a pytree (flashbax's flat-buffer shape).

Insertion writes a batch at the cursor modulo capacity (a scatter of O(batch), never a roll of
the whole buffer). Donate the buffer state in the jitted step so it is updated in place.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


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
    """Every leaf has leading axis `capacity`."""
    cursor: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def buffer_init(capacity: int, example: Transition) -> BufferState:
    """An empty buffer for `capacity` transitions shaped like `example` (one transition)."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be positive, got {capacity}")
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return BufferState(data=data, cursor=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def buffer_add(state: BufferState, batch: Transition) -> BufferState:
    """Writes a batch of transitions (leading axis B <= capacity) at the cursor."""
    n = jax.tree.leaves(batch)[0].shape[0]
    capacity = state.capacity
    if n > capacity:
        raise ValueError(f"cannot add {n} transitions to a buffer of capacity {capacity}")
    index = (state.cursor + jnp.arange(n)) % capacity
    data = jax.tree.map(lambda buf, x: buf.at[index].set(x), state.data, batch)
    return BufferState(
        data=data,
        cursor=(state.cursor + n) % capacity,
        size=jnp.minimum(state.size + n, capacity),
    )


def buffer_sample(state: BufferState, key: jax.Array, batch_size: int) -> Transition:
    """Uniform sample (with replacement) of `batch_size` stored transitions."""
    index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
    return jax.tree.map(lambda buf: buf[index], state.data)
