"""The replay buffer is written in place: no compiled training iteration of SAC or Q-learning
copies a buffer-sized array, whatever the number of updates per env step (with one, XLA's
fusion of the sample into the write once copied the buffer every env step). And the updates
of an env step, whose batches are drawn together before their loop, each get the batch
their own key draws."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import envs
from adasac_jax.buffer import BufferState, Transition, buffer_add, buffer_init, buffer_sample
from adasac_jax.dqn import DQNConfig, make_dqn
from adasac_jax.offpolicy import example_transition, run_updates
from adasac_jax.probe_envs import DiscreteChain, Reach1D
from adasac_jax.sac import SACConfig, make_sac

NUM_ENVS, BUFFER = 8, 40_000
SIZES = dict(num_envs=NUM_ENVS, batch_size=32, buffer_size=BUFFER, hidden=(8,),
             steps_per_iteration=4, learning_starts=64)  # fmt: skip


def buffer_copies(algo) -> list[str]:
    """The copy instructions of buffer-shaped arrays in the optimised train_iteration."""
    state = jax.eval_shape(algo.init, jax.random.PRNGKey(0))
    hlo = jax.jit(algo.train_iteration, donate_argnums=0).lower(state).compile().as_text()
    rows = BUFFER // NUM_ENVS
    pattern = re.compile(rf"= \w+\[{rows},{NUM_ENVS}[,\]]\S* copy\(")
    return [line.strip() for line in hlo.splitlines() if pattern.search(line)]


@pytest.mark.parametrize("updates", [1, 2])
@pytest.mark.parametrize("which", ["sac", "qlearning"])
def test_no_copy_of_the_buffer_per_env_step(which, updates):
    if which == "sac":
        config = SACConfig(**SIZES, grad_updates_per_step=updates)
        algo = make_sac(config, envs.AutoReset(Reach1D()))
    else:
        config = DQNConfig(**SIZES, grad_updates_per_step=updates)
        algo = make_dqn(config, envs.AutoReset(DiscreteChain()))
    assert buffer_copies(algo) == []


@struct.dataclass
class HoldsBuffer:
    buffer: BufferState
    updates: jax.Array


@pytest.mark.parametrize("updates", [1, 3])
def test_each_update_gets_the_batch_its_key_draws(updates):
    buffer = buffer_init(400, 4, example_transition(2, (1,)))
    for row in range(5):  # distinct rewards: env e of row r holds 10 r + e
        batch = jax.tree.map(
            lambda x: jnp.zeros((4, *x.shape), x.dtype), example_transition(2, (1,))
        )
        buffer = buffer_add(buffer, batch.replace(reward=10.0 * row + jnp.arange(4.0)))

    def sample(buffer, key) -> Transition:
        return buffer_sample(buffer, key, 8)

    def update(state, key_batch):
        key, batch = key_batch
        return state.replace(updates=state.updates + 1), (key, batch.reward)

    keys = jax.random.split(jax.random.PRNGKey(3), updates)
    state = HoldsBuffer(buffer=buffer, updates=jnp.zeros((), jnp.int32))
    state, (seen_keys, rewards) = jax.jit(run_updates, static_argnums=(0, 1))(
        update, sample, state, keys
    )
    assert int(state.updates) == updates
    np.testing.assert_array_equal(np.asarray(seen_keys), np.asarray(keys))
    for key, reward in zip(keys, rewards, strict=True):
        np.testing.assert_array_equal(np.asarray(reward), np.asarray(sample(buffer, key).reward))
    if updates > 1:  # the updates' batches differ
        assert not np.array_equal(np.asarray(rewards[0]), np.asarray(rewards[1]))
