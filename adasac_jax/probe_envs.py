"""Tiny pure-JAX tasks with known answers, for learning tests that compile in seconds.

They follow the navigation env's contract (envs.State, the success/collision/timeout/path_length
metrics, an rng in info) so that `envs.AutoReset` and every trainer run on them unchanged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import startup

startup.import_mjx_quietly()  # before brax imports mujoco.mjx

from brax.envs import base as brax_base  # noqa: E402

from envs.nav_env import State  # noqa: E402


def _state(obs, reward, terminated, truncated, info, success=None):
    zero = jnp.zeros(())
    metrics = {
        "success": (terminated if success is None else success).astype(jnp.float32),
        "collision": zero,
        "timeout": truncated.astype(jnp.float32),
        "path_length": zero,
    }
    return State(
        pipeline_state=None,
        obs=obs,
        reward=reward,
        done=terminated | truncated,
        metrics=metrics,
        info=info,
        terminated=terminated,
        truncated=truncated,
    )


class ContinuousBandit(brax_base.Env):
    """One step, one constant observation; reward = 1 - |a - target|^2 summed over 2 dims.

    The optimal action is `target` and its value is 1 (episodes end after one step).
    """

    def __init__(self, target=(0.5, -0.3)):
        self.target = jnp.asarray(target, jnp.float32)

    observation_size = property(lambda self: 1)
    action_size = property(lambda self: 2)
    backend = property(lambda self: "jax")

    def reset(self, rng):
        false = jnp.zeros((), bool)
        return _state(jnp.ones(1), jnp.zeros(()), false, false, {"rng": rng})

    def step(self, state, action):
        reward = 1.0 - jnp.sum(jnp.square(jnp.clip(action, -1, 1) - self.target))
        true, false = jnp.ones((), bool), jnp.zeros((), bool)
        return _state(jnp.ones(1), reward, true, false, state.info)


class Reach1D(brax_base.Env):
    """A point on [-1, 1] moves by 0.1 * action[0] per step toward a goal at +0.8.

    Reward -0.1 per step and +1 on reaching |x - 0.8| < 0.1 (terminated). Truncated after 30
    steps. The optimal policy drives right at full speed from the start x ~ U(-0.5, 0.5);
    action[1] is ignored (so the action space matches the navigation env's).
    """

    goal = 0.8
    max_steps = 30
    observation_size = property(lambda self: 2)
    action_size = property(lambda self: 2)
    backend = property(lambda self: "jax")

    def reset(self, rng):
        rng, key = jax.random.split(rng)
        x = jax.random.uniform(key, (), minval=-0.5, maxval=0.5)
        false = jnp.zeros((), bool)
        info = {"rng": rng, "x": x, "t": jnp.zeros((), jnp.int32)}
        return _state(self._obs(x), jnp.zeros(()), false, false, info)

    def step(self, state, action):
        x = jnp.clip(state.info["x"] + 0.1 * jnp.clip(action[0], -1, 1), -1.0, 1.0)
        t = state.info["t"] + 1
        success = jnp.abs(x - self.goal) < 0.1
        truncated = (t >= self.max_steps) & ~success
        reward = -0.1 + success.astype(jnp.float32)
        info = {**state.info, "x": x, "t": t}
        return _state(self._obs(x), reward, success, truncated, info)

    def _obs(self, x):
        return jnp.stack([x, self.goal - x])


class DiscreteChain(brax_base.Env):
    """Discrete probe for Q-learning: a chain of 6 cells, start at 0, goal at 5.

    Actions index a (num_actions, 2) table like the navigation env's `discrete_actions`; only
    the sign of its linear component matters (> 0 moves right, otherwise left). Reward +1 on
    reaching the goal, 0 elsewhere; truncated after 20 steps.
    """

    length = 6
    max_steps = 20
    observation_size = property(lambda self: 6)
    action_size = property(lambda self: 2)
    backend = property(lambda self: "jax")

    def __init__(self):
        self.discrete_actions = jnp.array([[-1.0, 0.0], [1.0, 0.0]])

    @property
    def num_discrete_actions(self) -> int:
        return 2

    def reset(self, rng):
        false = jnp.zeros((), bool)
        info = {"rng": rng, "cell": jnp.zeros((), jnp.int32), "t": jnp.zeros((), jnp.int32)}
        return _state(self._obs(info["cell"]), jnp.zeros(()), false, false, info)

    def step(self, state, action):
        move = jnp.where(action[0] > 0, 1, -1)
        cell = jnp.clip(state.info["cell"] + move, 0, self.length - 1)
        t = state.info["t"] + 1
        success = cell == self.length - 1
        truncated = (t >= self.max_steps) & ~success
        info = {**state.info, "cell": cell, "t": t}
        return _state(self._obs(cell), success.astype(jnp.float32), success, truncated, info)

    def _obs(self, cell):
        return jax.nn.one_hot(cell, self.length)
