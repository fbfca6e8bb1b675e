"""A few lines from a run directory to actions and test results:

policy = adasac_jax.load_policy("runs/improved_sac_dynamic_s0")
env = policy.make_env()                      # the scene and settings it was trained with
action = policy(obs)                         # one observation or a batch; deterministic
adasac_jax.evaluate(policy, scene="dense", episodes=100)   # eval.py's summary
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib
from typing import Any

import jax
import jax.numpy as jnp

import envs
from adasac_jax import trainer
from adasac_jax.algorithms import make_algorithm
from adasac_jax.checkpoint import CheckpointError
from adasac_jax.config import validate
from adasac_jax.run_dir import load_policy_params


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """A trained policy: `policy(obs)` maps an observation (obs_size,) or a batch
    (n, obs_size) to wheel commands in [-1, 1] (linear, angular), normalising the
    observation with the run's statistics. Deterministic unless built with
    `deterministic=False`, which then needs `policy(obs, key)`."""

    run_dir: pathlib.Path
    algo: str
    config: dict
    params: Any
    deterministic: bool
    _act: Any = dataclasses.field(repr=False)

    def __call__(self, obs, key: jax.Array | None = None) -> jax.Array:
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim not in (1, 2):
            raise ValueError(f"obs must be (obs_size,) or (n, obs_size), got shape {obs.shape}")
        if not self.deterministic and key is None:
            raise ValueError("a stochastic policy needs a key: policy(obs, key)")
        batch = obs[None] if obs.ndim == 1 else obs
        action = _jitted(self._act, self.deterministic)(self.params, batch, key)
        return action[0] if obs.ndim == 1 else action

    def scene(self, name: str | None = None) -> envs.SceneConfig:
        """The run's scene config (or scene `name` with the run's settings)."""
        return trainer.scene_config(self.config, name)

    def make_env(self, scene: str | None = None, batch_size: int | None = None) -> envs.NavEnv:
        """The raw env the policy was trained in (or scene `scene` with its settings);
        `batch_size`: the envs to be stepped together, which physics_impl="warp" needs."""
        return envs.NavEnv(self.scene(scene), batch_size=batch_size)


@functools.lru_cache(maxsize=16)
def _jitted(act, deterministic: bool):
    return jax.jit(lambda params, obs, key: act(params, obs, key, deterministic))


def load_policy(
    run_dir: str | pathlib.Path, checkpoint: int | None = None, deterministic: bool = True
) -> Policy:
    """The final policy of a run (or that of checkpoint `checkpoint`, an iteration).
    CheckpointError names what is missing or corrupt."""
    run_dir = pathlib.Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"no run directory at {run_dir}")
    cfg = trainer.read_config(run_dir)
    validate(cfg)
    env = envs.NavEnv(trainer.scene_config(cfg), batch_size=cfg["num_envs"])
    algo = make_algorithm(cfg["algo"], cfg, envs.AutoReset(env))
    params = load_policy_params(run_dir, cfg, algo, checkpoint)
    return Policy(run_dir, cfg["algo"], cfg, params, deterministic, algo.policy)


def evaluate(
    policy: Policy, scene: str | None = None, episodes: int = 100, split: str = "test",
    deterministic: bool | None = None, settings: dict | None = None,
) -> dict:  # fmt: skip
    """`episodes` episodes of the layout set `split` on `scene` (default: the policy's own):
    the summary eval.py prints (rates with Wilson intervals, return, path length). `settings`
    (sim-to-real settings, envs.SIM2REAL_FIELDS) replace those the run trained under."""
    det = policy.deterministic if deterministic is None else deterministic
    config = policy.scene(scene)
    if settings is not None:
        off = {key: getattr(envs.SceneConfig(), key) for key in envs.SIM2REAL_FIELDS}
        config = envs.with_settings(config, {**off, **settings}).validate()
    result = trainer.evaluate_policy(
        policy._act, policy.params, config, episodes, split, deterministic=det
    )
    return result["eval"]
