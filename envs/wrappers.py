"""Wrappers for batched rollouts: episode statistics and auto-reset to a fresh layout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base
from mujoco import mjx

from envs.nav_env import State

EPISODE_KEYS = ("return", "length", "success", "collision", "timeout", "path_length")
STATE_FIELDS = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state",
                "ctrl", "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat",
                "userdata")  # fmt: skip
"""The fields of mjx.Data that `mjx.step` reads (MuJoCo's integration state); every other
field is derived from them at the start of the next step."""


class AutoReset(brax_base.Wrapper):
    """Resets a finished env to a freshly drawn layout inside `step`, and counts episodes.

    Unlike brax's AutoResetWrapper (which restores the cached first state, so the same start and
    goal come back forever), every reset here draws a new layout from the env's own rng stream.
    The transition's reward, terminated, truncated and metrics are those of the step that ended
    the episode; `info["final_obs"]` keeps its last observation for bootstrapping, while `obs`
    is already the first observation of the next episode. After a reset `pipeline_state`
    holds the new episode's integration state (`STATE_FIELDS`); its derived arrays stay stale
    until the next step recomputes them.

    `metrics["episode/<key>"]` hold the finished episode's statistics on the step it ends (and
    zero elsewhere); weight them with `done` to average over episodes.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return self._with_stats(state, jnp.zeros(()), jnp.zeros((), jnp.int32))

    def step(self, state: State, action: jax.Array) -> State:
        nxt = self.env.step(state, action)
        episode_return = state.info["episode_return"] + nxt.reward
        episode_length = state.info["episode_length"] + 1
        rng, reset_key = jax.random.split(nxt.info["rng"])
        fresh = self._with_stats(self.env.reset(reset_key), jnp.zeros(()), jnp.zeros((), jnp.int32))
        stepped = self._with_stats(
            nxt.replace(info={**nxt.info, "rng": rng}), episode_return, episode_length
        )
        done = nxt.done

        def pick(a, b):
            return jnp.where(done, a, b)

        episode = {
            "return": episode_return,
            "length": episode_length.astype(jnp.float32),
            "success": nxt.metrics["success"],
            "collision": nxt.metrics["collision"],
            "timeout": nxt.metrics["timeout"],
            "path_length": nxt.metrics["path_length"],
        }
        metrics = {
            **nxt.metrics,
            **{f"episode/{k}": jnp.where(done, v, 0.0) for k, v in episode.items()},
        }
        info = jax.tree.map(pick, fresh.info, stepped.info)
        info["final_obs"] = nxt.obs
        # Only the integration state is selected: the derived arrays (poses, contacts, solver
        # data) are recomputed from it by the next mjx.step, and selecting all of mjx.Data
        # cost a third of the step on the CPU (benchmarks/env_profile.py).
        data, reset_data = nxt.pipeline_state, fresh.pipeline_state
        if isinstance(data, mjx.Data):
            data = data.replace(
                **{f: pick(getattr(reset_data, f), getattr(data, f)) for f in STATE_FIELDS}
            )
        else:  # any other pipeline state (the probe tasks have none) is selected whole
            data = jax.tree.map(pick, reset_data, data)
        return nxt.replace(
            pipeline_state=data,
            obs=pick(fresh.obs, nxt.obs),
            metrics=metrics,
            info=info,
        )

    def _with_stats(self, state: State, episode_return, episode_length) -> State:
        info = {
            **state.info,
            "episode_return": episode_return,
            "episode_length": episode_length,
        }
        if "final_obs" not in info:
            info["final_obs"] = state.obs
        metrics = dict(state.metrics)
        for key in EPISODE_KEYS:
            metrics.setdefault(f"episode/{key}", jnp.zeros(()))
        return state.replace(info=info, metrics=metrics)
