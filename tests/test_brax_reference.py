"""The harness that runs Brax's own trainers on our env (benchmarks/brax_reference.py)."""

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.wrappers import training as brax_wrappers

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "benchmarks"))
import brax_reference  # noqa: E402


def test_episodes_restart_whole_under_brax_auto_reset():
    """Brax's training wrappers (episode counter, auto-reset to the first state) around our
    env: episodes of a standing robot end at the time limit and only there, and our env's own
    step counter restarts with them. Without RestartsInfo that counter runs on, so every step
    after the first episode ends one."""
    length, batch, steps = 4, 2, 11
    env = brax_reference.brax_env("empty", episode_length=length)
    wrapped = brax_wrappers.wrap(env, episode_length=length)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    step = jax.jit(wrapped.step)
    dones, counters = [], []
    for _ in range(steps):
        state = step(state, jnp.zeros((batch, 2)))
        dones.append(np.asarray(state.done))
        counters.append(np.asarray(state.info["step"]))
    dones = np.stack(dones)
    ended = (np.arange(1, steps + 1) % length == 0)[:, None]
    np.testing.assert_array_equal(dones, np.broadcast_to(ended, dones.shape).astype(np.float32))
    np.testing.assert_array_equal(np.stack(counters)[-1], (steps % length) * np.ones(batch))
