"""Deterministic (or stochastic) test episodes in parallel, and their summary with intervals."""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.nav_env import OUTCOMES

ENDING = (*OUTCOMES, "path_length")
"""What an episode's last step records (the env's metrics there)."""
EVAL_KEYS = (*OUTCOMES, "return", "length", "path_length")
"""The per-episode results of an evaluation."""


def make_evaluator(env, policy: Callable, num_episodes: int, deterministic: bool = True):
    """Returns `evaluate(params, episode_keys) -> dict of per-episode arrays`.

    `env` is the raw env (no auto-reset); `episode_keys` is (num_episodes, 2), one key per
    episode (adasac_jax.layouts.episode_keys): it sets the episode's layout and, for a
    stochastic policy, its action noise, so an episode's outcome does not depend on how many
    others run beside it. Every episode plays until it terminates or is truncated; steps
    after that are ignored.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be positive, got {num_episodes}")
    max_steps = env.cfg.episode_length
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)

    def act(params, obs, key):  # one episode's sampled action (every policy takes a batch)
        return policy(params, obs[None], key, False)[0]

    def evaluate(params, episode_keys) -> dict[str, jax.Array]:
        keys = jax.vmap(jax.random.split)(episode_keys)  # (episodes, 2: reset, act, 2)
        state = reset(keys[:, 0])
        zeros = jnp.zeros(num_episodes)
        acc = {
            "active": jnp.ones(num_episodes, bool),
            "return": zeros,
            "length": zeros,
            **{k: zeros for k in ENDING},
        }

        def body(carry, t):
            state, acc = carry
            if deterministic:
                action = policy(params, state.obs, None, True)
            else:
                step_keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys[:, 1], t)
                action = jax.vmap(act, in_axes=(None, 0, 0))(params, state.obs, step_keys)
            nxt = step(state, action)
            live = acc["active"]
            out = {
                "active": live & ~nxt.done,
                "return": acc["return"] + jnp.where(live, nxt.reward, 0.0),
                "length": acc["length"] + live,
            }
            for k in ENDING:
                out[k] = jnp.where(live & nxt.done, nxt.metrics[k], acc[k])
            return (nxt, out), None

        (_, acc), _ = jax.lax.scan(body, (state, acc), jnp.arange(max_steps))
        return {k: acc[k] for k in EVAL_KEYS}

    return evaluate


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a proportion."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_interval(values: np.ndarray, z: float = 1.96) -> tuple[float, float, float]:
    """Mean and normal-approximation 95% interval (NaN for an empty sample)."""
    values = np.asarray(values, float)
    if values.size == 0:
        return (math.nan, math.nan, math.nan)
    mean = float(values.mean())
    half = z * float(values.std(ddof=1)) / math.sqrt(values.size) if values.size > 1 else 0.0
    return (mean, mean - half, mean + half)


def summarise(episodes: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Rates with Wilson intervals; return, and path length / time to goal of successes."""
    ep = {k: np.asarray(v) for k, v in episodes.items()}
    n = ep["success"].size
    out = {}
    for key in OUTCOMES:
        count = int(ep[key].sum())
        lo, hi = wilson_interval(count, n)
        out[f"{key}_rate"] = {"value": count / n, "low": lo, "high": hi}
    for name, values in (
        ("return", ep["return"]),
        ("path_length_success", ep["path_length"][ep["success"] > 0]),
        ("steps_to_goal_success", ep["length"][ep["success"] > 0]),
    ):
        mean, lo, hi = mean_interval(values)
        out[name] = {"value": mean, "low": lo, "high": hi}
    out["episodes"] = {"value": float(n), "low": float(n), "high": float(n)}
    return out


def markdown_table(summary: dict[str, dict[str, float]], control_dt: float) -> str:
    """The `summarise` output as a Markdown table with 95% intervals."""
    n = int(summary["episodes"]["value"])
    rows = [
        ("success rate", "success_rate", 100.0, "%"),
        ("collision rate", "collision_rate", 100.0, "%"),
        ("timeout rate", "timeout_rate", 100.0, "%"),
        ("mean return", "return", 1.0, ""),
        ("path length of successes", "path_length_success", 1.0, " m"),
        ("time to goal of successes", "steps_to_goal_success", control_dt, " s"),
    ]
    lines = [f"| metric ({n} episodes) | value | 95% interval |", "|---|---|---|"]
    for label, key, scale, unit in rows:
        s = summary[key]
        value, low, high = (scale * s[k] for k in ("value", "low", "high"))
        lines.append(f"| {label} | {value:.2f}{unit} | [{low:.2f}, {high:.2f}] |")
    return "\n".join(lines)
