"""Gymnasium interfaces of the MJX navigation scenes (`pip install -e ".[gym]"`).

    import gymnasium as gym
    import envs.gym  # registers AdaSacNav-<scene>-v0 for every scene

    env = gym.make("AdaSacNav-dynamic-v0")                       # one env, numpy in and out
    vec = gym.make_vec("AdaSacNav-dynamic-v0", num_envs=256,
                       vectorization_mode="vector_entry_point")  # the batched MJX env

`NavVectorEnv` steps all its envs in one jitted MJX call and resets finished ones in the same
step (Gymnasium's AutoresetMode.SAME_STEP): the returned observation is then the new episode's
first, and `info["final_obs"]` / `info["final_info"]` (masked by `info["_final_obs"]`) hold the
ended episode's last observation and its outcome. Observations are float32 vectors (see
docs/deploy.md for their layout), actions two wheel commands in [-1, 1].
"""

from __future__ import annotations

import gymnasium
import jax
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

import envs
from envs.nav_env import OUTCOMES


def _spaces(env: envs.NavEnv) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
    return obs, spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)


def _actions(actions, shape: tuple[int, ...]) -> np.ndarray:
    actions = np.asarray(actions, np.float32)
    if actions.shape != shape or not np.all(np.isfinite(actions)):
        raise ValueError(f"actions must be finite with shape {shape}, got {actions!r:.80}")
    return actions


class NavGymEnv(gymnasium.Env):
    """One env of scene `scene` (or of `config`, an envs.SceneConfig). Each reset draws a new
    layout from the seed; `info` holds the outcome and the distance to the goal."""

    metadata = {"render_modes": []}

    def __init__(self, scene: str = "dynamic", config: envs.SceneConfig | None = None):
        self.env = envs.make(scene, config)
        self.observation_space, self.action_space = _spaces(self.env)
        self._reset, self._step = jax.jit(self.env.reset), jax.jit(self.env.step)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        key = jax.random.PRNGKey(int(self.np_random.integers(2**31)))
        self._state = self._reset(key)
        return np.asarray(self._state.obs, np.float32), {}

    def step(self, action):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        self._state = self._step(self._state, _actions(action, (2,)))
        state = self._state
        info = {k: bool(state.metrics[k]) for k in OUTCOMES}
        info["distance_to_goal"] = float(state.metrics["distance_to_goal"])
        return (np.asarray(state.obs, np.float32), float(state.reward), bool(state.terminated),
                bool(state.truncated), info)  # fmt: skip


class NavVectorEnv(VectorEnv):
    """`num_envs` envs of scene `scene` stepped together as one batched MJX program, each
    finished env reset in the same step to a fresh layout."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 16, scene: str = "dynamic",
                 config: envs.SceneConfig | None = None):  # fmt: skip
        if num_envs < 1:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.num_envs = num_envs
        self.env = envs.AutoReset(envs.make(scene, config))
        self.single_observation_space, self.single_action_space = _spaces(self.env)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(jax.vmap(self.env.reset))
        self._step = jax.jit(envs.batch_step(self.env))
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        key = jax.random.PRNGKey(int(self.np_random.integers(2**31)))
        self._state = self._reset(jax.random.split(key, self.num_envs))
        return np.asarray(self._state.obs, np.float32), {}

    def step(self, actions):
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        self._state = state = self._step(self._state, _actions(actions, (self.num_envs, 2)))
        done = np.asarray(state.done)
        info = {}
        if done.any():
            info["final_obs"] = np.asarray(state.info["final_obs"], np.float32)
            info["_final_obs"] = done
            info["final_info"] = {k: np.asarray(state.metrics[f"episode/{k}"], bool)
                                  for k in OUTCOMES}  # fmt: skip
            info["final_info"].update({f"_{k}": done for k in OUTCOMES})
            info["_final_info"] = done
        return (np.asarray(state.obs, np.float32), np.asarray(state.reward, np.float64),
                np.asarray(state.terminated), np.asarray(state.truncated), info)  # fmt: skip


def env_id(scene: str) -> str:
    return f"AdaSacNav-{scene}-v0"


for _scene in envs.scene_names():
    if env_id(_scene) not in gymnasium.registry:
        gymnasium.register(
            id=env_id(_scene),
            entry_point="envs.gym:NavGymEnv",
            vector_entry_point="envs.gym:NavVectorEnv",
            kwargs={"scene": _scene},
        )
