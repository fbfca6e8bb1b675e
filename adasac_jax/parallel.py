"""Data parallelism over devices with jax.sharding: the data axis every algorithm's functions
see (`Shards`) and the wrapper that runs them on a `Mesh` with `jax.shard_map`.

Each device steps `num_envs / D` envs, keeps the replay columns of those envs and computes
gradients on `batch_size / D` rows; parameters, optimiser states, observation statistics,
counters and the state's key are replicated and stay identical, because gradients are
averaged with `lax.pmean` and every other replicated quantity is built from collectives.

Randomness is keyed by *global row*: the key of env (or batch row) `i` is
`fold_in(key, i)`, whichever device holds it. Each device therefore draws its own streams,
and a run on 1 device and on 4 devices draws the same numbers for the same rows, so the two
agree up to the order of floating-point sums (tests/multidevice_checks.py).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

AXIS = "data"


@dataclasses.dataclass(frozen=True)
class Shards:
    """The data axis as one device's program sees it. `count == 1` (the default) is the
    single-device program: no axis is bound and every collective is the identity."""

    count: int = 1
    axis: str = AXIS

    def local(self, total: int, name: str) -> int:
        """`total / count`; a ValueError naming `name` when it does not divide."""
        if total % self.count:
            raise ValueError(f"{name}={total} is not divisible by the {self.count} devices")
        return total // self.count

    def index(self) -> jax.Array:
        """This device's position on the data axis (0 on one device)."""
        return jax.lax.axis_index(self.axis) if self.count > 1 else jnp.zeros((), jnp.int32)

    def mean(self, tree):
        return jax.lax.pmean(tree, self.axis) if self.count > 1 else tree

    def sum(self, tree):
        return jax.lax.psum(tree, self.axis) if self.count > 1 else tree

    def rows(self, local_rows: int) -> jax.Array:
        """Global indices of this device's `local_rows` rows (envs or batch rows)."""
        return self.index() * local_rows + jnp.arange(local_rows)

    def row_keys(self, key: jax.Array, local_rows: int) -> jax.Array:
        """One key per local row, `fold_in(key, global row)`: the same for a row on any
        number of devices."""
        return keys_for(key, self.rows(local_rows))

    def moments(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Mean and variance over axis 0 of every device's `x` (equal sizes per device)."""
        mean = self.mean(x.mean(0))
        return mean, self.mean(jnp.square(x - mean).mean(0))


ONE_DEVICE = Shards()
"""The single-device program (the default of every function that takes `shards`)."""


def keys_for(key: jax.Array, ids: jax.Array) -> jax.Array:
    """`fold_in(key, id)` for every id: one key per row, env or sample."""
    return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, ids)


def row_keys(key: jax.Array, rows: int) -> jax.Array:
    """`fold_in(key, i)` for i < rows: the per-row keys of a batch outside data parallelism."""
    return keys_for(key, jnp.arange(rows))


def make_mesh(num_devices: int) -> Mesh:
    """A one-axis mesh over the first `num_devices` of jax.devices() (all hosts)."""
    available = jax.devices()
    if num_devices < 1:
        raise ValueError(f"devices must be positive, got {num_devices}")
    if num_devices > len(available):
        raise ValueError(
            f"devices={num_devices} but JAX sees {len(available)} {available[0].platform} device(s)"
        )
    if jax.process_count() > 1 and num_devices != len(available):
        raise ValueError(
            f"devices={num_devices}: a multi-host run uses every device "
            f"({len(available)} over {jax.process_count()} processes)"
        )
    return Mesh(np.asarray(available[:num_devices]), (AXIS,))


def state_specs(state):
    """PartitionSpecs of a training state: `env_state` split along its env axis, a replay
    buffer's columns (axis 1: envs) split likewise, everything else replicated."""
    specs = jax.tree.map(lambda _: PartitionSpec(), state)
    if getattr(state, "env_state", None) is not None:
        specs = specs.replace(
            env_state=jax.tree.map(lambda _: PartitionSpec(AXIS), state.env_state)
        )
    if getattr(state, "buffer", None) is not None:
        data = jax.tree.map(lambda _: PartitionSpec(None, AXIS), state.buffer.data)
        specs = specs.replace(buffer=specs.buffer.replace(data=data))
    return specs


def data_parallel(algo, mesh: Mesh):
    """The algorithm's init, prefill and train_iteration as functions of global arrays:
    each runs per device under `jax.shard_map` (the algorithm must have been built with
    `Shards(count=mesh.size)`). Returns (init, prefill, train_iteration); jit them."""
    count = mesh.shape[AXIS]
    one_device = jax.vmap(algo.init, in_axes=None, axis_size=count, axis_name=AXIS)
    specs = state_specs(jax.eval_shape(one_device, jax.random.PRNGKey(0)))  # structure only
    replicated = PartitionSpec()
    # MJX's solver mixes per-device and constant values in lax.cond, which the varying-axis
    # checker rejects; replication of the outputs is checked by tests/multidevice_checks.py.
    shard = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)
    init = shard(algo.init, in_specs=(replicated,), out_specs=specs)
    prefill = shard(algo.prefill, in_specs=(specs,), out_specs=specs)
    iterate = shard(algo.train_iteration, in_specs=(specs,), out_specs=(specs, replicated))
    return init, prefill, iterate


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """`jax.distributed.initialize` when a coordinator is given, JAX_COORDINATOR_ADDRESS is
    set, or SLURM / Open MPI launched several tasks (JAX detects their ids itself). Returns
    whether this process is part of a multi-process run. Call before anything else uses JAX."""
    launched = any(
        int(os.environ.get(name, "1")) > 1 for name in ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE")
    )
    wanted = coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS") or launched
    if wanted and not jax.distributed.is_initialized():
        jax.distributed.initialize(coordinator_address, num_processes, process_id)
    return jax.process_count() > 1


def sync_processes(name: str) -> None:
    """A barrier across processes (nothing on one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
