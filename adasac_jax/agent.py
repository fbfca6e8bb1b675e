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
    - `set_learning_rates(state, rates) -> state`: the state with the learning rates of
      `rates` (names of `learning_rates`, the config's fields) written into its optimiser
      states, as a resume with a new --actor-lr does; nothing else changes.
    """

    config: Any
    init: Callable[[jax.Array], Any]
    prefill: Callable[[Any], Any]
    train_iteration: Callable[[Any], tuple[Any, dict]]
    policy: Callable[..., jax.Array]
    set_learning_rates: Callable[[Any, dict], Any]
    learning_rates: tuple[str, ...]
    """The config fields that are learning rates (what set_learning_rates takes)."""


def like(old, value):
    """`value` as an array of `old`'s dtype, on `old`'s devices (a restored, committed state
    stays committed, so the next call does not compile again)."""
    new = jax.numpy.asarray(value, old.dtype)
    return jax.device_put(new, old.sharding) if isinstance(old, jax.Array) else new


def with_learning_rate(opt_state, rate):
    """An `optax.inject_hyperparams` state with its learning rate replaced by `rate`."""
    new = like(opt_state.hyperparams["learning_rate"], rate)
    return opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": new})


def set_clipped_adam_rate(state, rates: dict):
    """`set_learning_rates` of an algorithm with one rate, `learning_rate`, in an
    `optax.chain(clip_by_global_norm, inject_hyperparams(adam))` at `state.opt_state`."""
    check_rates(rates, ("learning_rate",))
    if "learning_rate" not in rates:
        return state
    clip, adam = state.opt_state
    return state.replace(opt_state=(clip, with_learning_rate(adam, rates["learning_rate"])))


def check_rates(rates: dict, names: tuple[str, ...]) -> None:
    unknown = sorted(set(rates) - set(names))
    if unknown:
        raise ValueError(f"{', '.join(unknown)} is not a learning rate of this algorithm "
                         f"({', '.join(names)})")  # fmt: skip
