"""Seeds as a batch axis: an algorithm's functions vmapped over a leading seed axis, with
masks that keep some seeds as they are (purejaxrl's `jax.vmap(make_train(config))(keys)`,
split into the pieces train.py checkpoints and logs between)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from adasac_jax.agent import Algorithm


@dataclasses.dataclass(frozen=True)
class SeedBatch:
    """`algo`'s functions over a leading seed axis; the caller jits them.

    - `init(keys) -> state`: keys (seeds, 2), one per seed;
    - `prefill(state, fresh) -> state`: prefills the seeds where `fresh` (bool per seed) is
      true, keeps the others;
    - `train_iteration(state, active) -> (state, metrics)`: one iteration of every seed; a seed
      where `active` is false keeps its state (no env step, no update, no counter moves);
      its metrics are computed but mean nothing.
    """

    algo: Algorithm
    init: Callable
    prefill: Callable
    train_iteration: Callable


def keep_where(mask: jax.Array, new, old):
    """`new` for the seeds where `mask` is true, `old` for the others (leaf by leaf)."""

    def pick(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(pick, new, old)


def batch_seeds(algo: Algorithm) -> SeedBatch:
    def prefill(state, fresh):
        return keep_where(fresh, jax.vmap(algo.prefill)(state), state)

    def train_iteration(state, active):
        new, metrics = jax.vmap(algo.train_iteration)(state)
        return keep_where(active, new, state), metrics

    return SeedBatch(algo, jax.vmap(algo.init), prefill, train_iteration)


def take(state, i: int):
    """Seed i's state of a batched state."""
    return jax.tree.map(lambda x: x[i], state)


def put(state, i: int, seed_state):
    """The batched state with seed i's state replaced."""
    return jax.tree.map(lambda x, y: x.at[i].set(y), state, seed_state)
