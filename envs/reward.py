"""Reward terms and weightings of paper section 3.1 (formulas in docs/reward.md).

All functions act on one env (scalars and a lidar vector) so that they vmap per env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.config import RewardConfig

TERMS = ("r_dis", "r_obs", "r_smo", "goal", "collision")
"""The reward's named terms, in `reward_terms`' order; logged as `reward/<term>`."""
WEIGHTS = ("w1", "w2", "w3")
"""The weights of r_dis, r_obs and r_smo; logged as `weight/<name>`."""
TERM_KEYS = tuple(f"reward/{t}" for t in TERMS)
WEIGHT_KEYS = tuple(f"weight/{w}" for w in WEIGHTS)


def reward_terms(
    cfg: RewardConfig,
    d_pre: jax.Array,
    d_cur: jax.Array,
    d_obs: jax.Array,
    action: jax.Array,
    prev_action: jax.Array,
    success: jax.Array,
    collision: jax.Array,
) -> dict[str, jax.Array]:
    """The unweighted named terms.

    r_dis = d_pre - d_cur (metres toward the goal this step);
    r_obs = -obstacle_penalty if d_obs < d_safe else obstacle_lambda * d_obs;
    r_smo = -|a_t - a_{t-1}|^2; goal = 1 on success; collision = 1 on collision.
    """
    r_obs = jnp.where(d_obs < cfg.d_safe, -cfg.obstacle_penalty, cfg.obstacle_lambda * d_obs)
    return {
        "r_dis": d_pre - d_cur,
        "r_obs": r_obs,
        "r_smo": -jnp.sum(jnp.square(action - prev_action)),
        "goal": success.astype(jnp.float32),
        "collision": collision.astype(jnp.float32),
    }


def obstacle_density(cfg: RewardConfig, ranges: jax.Array) -> jax.Array:
    """Fraction of lidar beams that see an obstacle closer than `density_radius`."""
    return jnp.mean(ranges < cfg.density_radius)


def goal_proximity(cfg: RewardConfig, d_goal: jax.Array) -> jax.Array:
    """1 at the goal, falling linearly to 0 at `proximity_radius` and beyond."""
    return jnp.clip(1.0 - d_goal / cfg.proximity_radius, 0.0, 1.0)


def reward_weights(cfg: RewardConfig, density: jax.Array, proximity: jax.Array) -> jax.Array:
    """(w1, w2, w3), summing to one.

    fixed:    (w1, w2, w3) from the config.
    adaptive: w1 = w1_lo + (w1_hi - w1_lo) * proximity, w2 = w2_lo + (w2_hi - w2_lo) * density,
              w3 = 1 - w1 - w2 (>= 0 since w1_hi + w2_hi <= 1 is validated).
    """
    if cfg.weighting == "fixed":
        return jnp.array([cfg.w1, cfg.w2, cfg.w3], dtype=jnp.float32)
    w1 = cfg.w1_range[0] + (cfg.w1_range[1] - cfg.w1_range[0]) * proximity
    w2 = cfg.w2_range[0] + (cfg.w2_range[1] - cfg.w2_range[0]) * density
    return jnp.stack([w1, w2, 1.0 - w1 - w2]).astype(jnp.float32)


def total_reward(cfg: RewardConfig, terms: dict[str, jax.Array], weights: jax.Array) -> jax.Array:
    """w1 * dis_scale * r_dis + w2 * r_obs + w3 * smo_scale * r_smo + bonus - penalty."""
    shaped = (
        weights[0] * cfg.dis_scale * terms["r_dis"]
        + weights[1] * terms["r_obs"]
        + weights[2] * cfg.smo_scale * terms["r_smo"]
    )
    return shaped + cfg.goal_bonus * terms["goal"] - cfg.collision_penalty * terms["collision"]
