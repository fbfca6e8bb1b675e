"""Wrappers for batched rollouts: episode statistics and auto-reset to a fresh layout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base
from mujoco import mjx

from envs.nav_env import OUTCOMES, State

EPISODE_KEYS = ("return", "length", *OUTCOMES, "path_length")
"""The statistics of a finished episode, logged as `episode/<key>`."""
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

    `step` is one env's step (vmap it); `step_batch` steps a batch and computes the resets of
    its finished envs only, `ceil(batch / reset_chunks)` at a time, as many chunks as needed.
    Both give the same states (up to float rounding) from the same keys.
    """

    def __init__(self, env: brax_base.Env, reset_chunks: int = 16):
        super().__init__(env)
        if reset_chunks < 1:
            raise ValueError(f"reset_chunks must be positive, got {reset_chunks}")
        self.reset_chunks = reset_chunks

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return self._with_stats(state, jnp.zeros(()), jnp.zeros((), jnp.int32))

    def step(self, state: State, action: jax.Array) -> State:
        stepped, reset_key = self._advance(state, action)
        fresh = _restart_part(self.reset(reset_key))
        part = jax.tree.map(
            lambda a, b: jnp.where(stepped.done, a, b), fresh, _restart_part(stepped)
        )
        return _with_restart_part(stepped, part)

    def step_batch(self, state: State, action: jax.Array) -> State:
        """`jax.vmap(self.step)(state, action)`, with a reset computed only for each env that
        finished (a reset costs about a sixth of the env step; most steps end few episodes)."""
        stepped, reset_key = jax.vmap(self._advance)(state, action)
        done = stepped.done
        batch = done.shape[0]
        chunk = -(-batch // self.reset_chunks)
        # the finished envs' indices first; `batch` (out of range: not written) pads the rest
        order = jnp.nonzero(done, size=batch + (-batch % chunk), fill_value=batch)[0]
        finished = done.sum()

        def restart_chunk(c, part):
            rows = jax.lax.dynamic_slice(order, (c * chunk,), (chunk,))
            fresh = _restart_part(jax.vmap(self.reset)(reset_key[jnp.minimum(rows, batch - 1)]))
            return jax.tree.map(lambda x, f: x.at[rows].set(f, mode="drop"), part, fresh)

        chunks = (finished + chunk - 1) // chunk
        part = jax.lax.fori_loop(0, chunks, restart_chunk, _restart_part(stepped))
        return _with_restart_part(stepped, part)

    def _advance(self, state: State, action: jax.Array) -> tuple[State, jax.Array]:
        """One env's step with its episode statistics and metrics, not yet reset, and the key
        its reset (if it finished) draws from."""
        nxt = self.env.step(state, action)
        episode_return = state.info["episode_return"] + nxt.reward
        episode_length = state.info["episode_length"] + 1
        rng, reset_key = jax.random.split(nxt.info["rng"])
        done = nxt.done
        episode = {
            "return": episode_return,
            "length": episode_length.astype(jnp.float32),
            **{k: nxt.metrics[k] for k in (*OUTCOMES, "path_length")},
        }
        metrics = {
            **nxt.metrics,
            **{f"episode/{k}": jnp.where(done, v, 0.0) for k, v in episode.items()},
        }
        info = {
            **nxt.info,
            "rng": rng,
            "episode_return": episode_return,
            "episode_length": episode_length,
            "final_obs": nxt.obs,
        }
        return nxt.replace(metrics=metrics, info=info), reset_key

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


def _restart_part(state: State) -> dict:
    """What a reset replaces: the observation, the info but the terminal observation, and the
    integration state of an mjx.Data (the derived arrays are recomputed by the next
    mjx.step, and selecting all of mjx.Data cost a third of the step on the CPU:
    benchmarks/env_profile.py); any other pipeline state (the probe tasks have none) whole."""
    data = state.pipeline_state
    if isinstance(data, mjx.Data):
        data = {f: getattr(data, f) for f in STATE_FIELDS}
    info = {k: v for k, v in state.info.items() if k != "final_obs"}
    return {"obs": state.obs, "info": info, "pipeline_state": data}


def _with_restart_part(state: State, part: dict) -> State:
    data = part["pipeline_state"]
    if isinstance(state.pipeline_state, mjx.Data):
        data = state.pipeline_state.replace(**data)
    info = {**part["info"], "final_obs": state.info["final_obs"]}
    return state.replace(obs=part["obs"], info=info, pipeline_state=data)


def batch_step(env: brax_base.Env):
    """`step(states, actions)` over a batch of envs: AutoReset's `step_batch`, which computes
    resets for the finished envs only, else `jax.vmap(env.step)`."""
    return env.step_batch if isinstance(env, AutoReset) else jax.vmap(env.step)
