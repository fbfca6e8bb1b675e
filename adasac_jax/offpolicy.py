"""What the off-policy algorithms (SAC, Q-learning) share: acting into a replay buffer."""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from adasac_jax.buffer import Transition, buffer_add
from adasac_jax.normalizer import stats_update
from adasac_jax.parallel import ONE_DEVICE, Shards
from adasac_jax.rollout import step_statistics
from envs.wrappers import batch_step


def make_collector(
    env, num_envs: int, normalize_obs: bool, shards: Shards = ONE_DEVICE
) -> Callable:
    """Returns `collect(state, env_action, stored_action) -> (state, step_stats)`.

    Steps every env once with `env_action`, stores the transitions (with `stored_action`, for
    example a discrete index) in `state.buffer`, updates the observation statistics and the
    counters. `state` has fields env_state, buffer, obs_stats and counters. `num_envs` counts
    every device's envs; `state.env_state` holds this device's.
    """
    step_batch = batch_step(env)

    def collect(state, env_action, stored_action):
        env_state = state.env_state
        nxt = step_batch(env_state, env_action)
        transition = Transition(
            obs=env_state.obs,
            action=stored_action,
            reward=nxt.reward,
            next_obs=nxt.info["final_obs"],
            terminated=nxt.terminated,
            truncated=nxt.truncated,
        )
        stats = state.obs_stats
        if normalize_obs:
            stats = stats_update(stats, env_state.obs, shards)
        counters = state.counters.replace(
            env_steps=state.counters.env_steps + num_envs,
            episodes=state.counters.episodes + shards.sum(nxt.done.sum().astype(jnp.int32)),
        )
        state = state.replace(
            env_state=nxt,
            buffer=buffer_add(state.buffer, transition),
            obs_stats=stats,
            counters=counters,
        )
        return state, step_statistics(nxt)

    return collect


def run_updates(update: Callable, sample: Callable, state, keys: jax.Array) -> tuple:
    """One env step's gradient updates, one per entry of `keys` (its leading axis; an entry
    may hold several keys), on the buffer `collect` has just written:
    `lax.scan(update, state, (keys, batches))` with `update(state, (key, batch))`.

    Every update's batch is drawn before the loop, `sample(buffer, key)` vmapped over the
    keys: one gather of updates x batch rows instead of one per update (as Brax's SAC samples
    once per env step). The buffer does not change during the updates, so these are the
    batches each update would draw itself with its key. The draw and the updates sit in a
    conditional on the buffer holding something (always true after collect): without it, a
    gather next to the buffer's dynamic-update-slice is fused with it and XLA copies the
    buffer's env-written leaves every env step (on the CPU: SAC 5x to 6x slower with a 1M
    buffer, docs/lab/benchmarks.md).
    """

    def updates(state):
        batches = jax.vmap(sample, in_axes=(None, 0))(state.buffer, keys)
        return jax.lax.scan(update, state, (keys, batches))

    def never(state):  # the buffer is empty: unreachable after collect
        shapes = jax.eval_shape(updates, state)[1]
        return state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    return jax.lax.cond(state.buffer.size > 0, updates, never, state)


def make_prefill(collect: Callable, num_envs: int, learning_starts: int, random_action: Callable):
    """Returns `prefill(state) -> state`: uniform random actions until `learning_starts`
    transitions are stored. `random_action(key) -> (env_action, stored_action)`."""
    steps = math.ceil(learning_starts / num_envs)

    def prefill(state):
        def body(state, key):
            return collect(state, *random_action(key))[0], None

        key, sub = jax.random.split(state.key)
        state, _ = jax.lax.scan(body, state.replace(key=key), jax.random.split(sub, steps))
        return state

    return prefill


def example_transition(obs_size: int, action_shape: tuple, action_dtype=jnp.float32) -> Transition:
    """One zero transition, the template a buffer is allocated from."""
    return Transition(
        obs=jnp.zeros(obs_size),
        action=jnp.zeros(action_shape, action_dtype),
        reward=jnp.zeros(()),
        next_obs=jnp.zeros(obs_size),
        terminated=jnp.zeros((), bool),
        truncated=jnp.zeros((), bool),
    )
