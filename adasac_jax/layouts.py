"""The two fixed layout sets every run is scored on, the same for every run and algorithm.

- `validation`: periodic evaluations during training, time-to-success checks and anything
  used to choose settings (presets, bands, budgets).
- `test`: the reported tables only.

Episode i of a set plays the layout of `fold_in(root, i)`, so the first k episodes of a set
are the same whatever its size, and two runs scored on a set are paired episode by episode.
Each root is a raw threefry key whose first word is non-zero: `jax.random.PRNGKey(seed)` for
0 <= seed < 2**32 (every training seed, see `check_seed`) is (0, seed), so no training key
equals a root, and nothing in training derives from one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

SPLITS = ("validation", "test")
_ROOT_WORDS = {"validation": (0xADA5AC, 0x0A11D), "test": (0xADA5AC, 0x07E57)}
MAX_SEED = 2**31 - 1
"""Largest training seed (keys of seeds in [0, 2**32) start with a zero word)."""


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ValueError(f"unknown layout set {split!r}; choose one of {', '.join(SPLITS)}")
    return split


def check_seed(seed: int) -> int:
    """A ValueError unless 0 <= seed <= MAX_SEED (what keeps training off the layout roots)."""
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return seed


def root_key(split: str) -> jax.Array:
    """The raw key (uint32[2]) of a layout set."""
    return jnp.asarray(np.array(_ROOT_WORDS[check_split(split)], np.uint32))


def episode_keys(split: str, episodes: int) -> jax.Array:
    """Keys of episodes 0 .. episodes - 1 of a set: (episodes, 2) uint32."""
    if episodes < 1:
        raise ValueError(f"episodes must be positive, got {episodes}")
    root = root_key(split)
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.arange(episodes))
