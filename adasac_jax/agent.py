"""The contract every algorithm returns, shared by the trainer, evaluation and eval.py.

`make_<algo>(config, env)` returns an `Algorithm` of pure functions over its own state
dataclass. Every state has `counters` (rollout.Counters), `key`, and a `policy_params`
property; off-policy states also hold a replay `buffer`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
from flax import struct

from adasac_jax.normalizer import RunningStats


@struct.dataclass
class PolicyParams:
    """What a policy needs to act: its network weights and the observation statistics."""

    actor: Any
    obs_stats: RunningStats | None


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """The functions `make_sac`, `make_ppo` and `make_dqn` return; the caller jits them.

    - `init(key) -> state`: networks, optimisers, buffers, reset envs.
    - `prefill(state) -> state`: random-action transitions before learning (identity for
      on-policy methods).
    - `train_iteration(state) -> (state, metrics)`: one jitted iteration of env steps and
      updates; `metrics["finite/<quantity>"]` flag non-finite values for the NaN guard.
    - `policy(params, obs, key, deterministic) -> action`: the env's continuous action for a
      batch of observations.
    """

    config: Any
    init: Callable[[jax.Array], Any]
    prefill: Callable[[Any], Any]
    train_iteration: Callable[[Any], tuple[Any, dict]]
    policy: Callable[..., jax.Array]
