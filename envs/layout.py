"""Random feasible layouts (start, goal, obstacles, mover velocities) and mover motion.

Sampling is rejection sampling with a fixed number of candidates per object, so it has a fixed
shape and vmaps: each object keeps its first feasible candidate. Feasible means
- the goal is at least `min_goal_distance` from the start;
- every obstacle keeps `start_clearance` (surface to surface) from the start and the goal
  (movers keep `mover_start_clearance` from the start);
- pillars keep a passage of one robot diameter plus 0.1 m from each other and from the walls, so
  pillars never fuse into a barrier.
An obstacle with no feasible candidate (rare; reported as `layout/parked`) is parked outside the
walls, where the robot cannot reach it and the lidar sees the wall first.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.config import SceneConfig
from envs.scene import PARK_OFFSET


@struct.dataclass
class Layout:
    start_xy: jax.Array
    start_yaw: jax.Array
    goal_xy: jax.Array
    obstacle_xy: jax.Array
    """(num_pillars + num_movers, 2), pillars first."""
    obstacle_vel: jax.Array
    """(num_pillars + num_movers, 2); zero for pillars."""
    parked: jax.Array
    """Number of obstacles that found no feasible place."""


def passage_width(cfg: SceneConfig) -> float:
    return 2 * cfg.robot.collision_radius + 0.1


def sample_layout(key: jax.Array, cfg: SceneConfig) -> Layout:
    """Draws one feasible layout of `cfg`."""
    k_start, k_yaw, k_goal, k_pillars, k_movers, k_vel = jax.random.split(key, 6)
    h = cfg.arena_half_size
    n_cand = cfg.layout_candidates
    robot_r = cfg.robot.collision_radius
    spawn = h - robot_r - cfg.start_clearance
    start = jax.random.uniform(k_start, (2,), minval=-spawn, maxval=spawn)
    yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)

    goals = jax.random.uniform(k_goal, (n_cand, 2), minval=-spawn, maxval=spawn)
    goal_dist = jnp.linalg.norm(goals - start, axis=-1)
    ok = goal_dist >= cfg.min_goal_distance
    # The farthest candidate stands in if none is far enough (then the arena test in
    # SceneConfig.validate makes that vanishingly rare).
    goal = goals[jnp.where(ok.any(), jnp.argmax(ok), jnp.argmax(goal_dist))]

    passage = passage_width(cfg)

    def place_pillar(placed, inputs):
        key, index = inputs
        r = cfg.pillar_radius
        bound = h - r - passage
        cand = jax.random.uniform(key, (n_cand, 2), minval=-bound, maxval=bound)
        clear = r + robot_r + cfg.start_clearance
        ok = jnp.linalg.norm(cand - start, axis=-1) >= clear
        ok &= jnp.linalg.norm(cand - goal, axis=-1) >= clear
        gaps = jnp.linalg.norm(cand[:, None] - placed[None], axis=-1)
        ok &= jnp.all(gaps >= 2 * r + passage, axis=-1)
        found = ok.any()
        xy = jnp.where(found, cand[jnp.argmax(ok)], _park(index, h))
        return placed.at[index].set(xy), ~found

    pillars = jnp.full((cfg.num_pillars, 2), 1e3)
    pillar_parked = jnp.zeros((cfg.num_pillars,), bool)
    if cfg.num_pillars:  # (a scan body is traced even for zero iterations)
        pillar_keys = jax.random.split(k_pillars, cfg.num_pillars)
        pillars, pillar_parked = jax.lax.scan(
            place_pillar, pillars, (pillar_keys, jnp.arange(cfg.num_pillars))
        )

    def place_mover(key, index):
        r = cfg.mover_radius
        bound = h - r
        cand = jax.random.uniform(key, (n_cand, 2), minval=-bound, maxval=bound)
        ok = jnp.linalg.norm(cand - start, axis=-1) >= r + robot_r + cfg.mover_start_clearance
        ok &= jnp.linalg.norm(cand - goal, axis=-1) >= r + robot_r + cfg.start_clearance
        found = ok.any()
        return jnp.where(found, cand[jnp.argmax(ok)], _park(index, h)), ~found

    mover_index = cfg.num_pillars + jnp.arange(cfg.num_movers)
    movers, mover_parked = jax.vmap(place_mover)(
        jax.random.split(k_movers, cfg.num_movers), mover_index
    )
    k_dir, k_speed = jax.random.split(k_vel)
    heading = jax.random.uniform(k_dir, (cfg.num_movers,), minval=-jnp.pi, maxval=jnp.pi)
    lo, hi = cfg.mover_speed
    speed = jax.random.uniform(k_speed, (cfg.num_movers,), minval=lo, maxval=hi)
    speed = jnp.where(mover_parked, 0.0, speed)
    mover_vel = speed[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)

    return Layout(
        start_xy=start,
        start_yaw=yaw,
        goal_xy=goal,
        obstacle_xy=jnp.concatenate([pillars, movers]).reshape(cfg.num_obstacles, 2),
        obstacle_vel=jnp.concatenate([jnp.zeros((cfg.num_pillars, 2)), mover_vel]).reshape(
            cfg.num_obstacles, 2
        ),
        parked=pillar_parked.sum() + mover_parked.sum(),
    )


def _park(index, h):
    return jnp.stack([h + PARK_OFFSET + index, h + PARK_OFFSET]).astype(jnp.float32)


def advance_movers(
    xy: jax.Array, vel: jax.Array, radius: jax.Array, half_size: float, dt: float
) -> tuple[jax.Array, jax.Array]:
    """Moves obstacles at constant velocity for `dt`, reflecting them off the walls.

    `radius` is per obstacle; parked or static obstacles have zero velocity and stay put.
    """
    bound = half_size - radius[:, None]
    moving = jnp.any(vel != 0, axis=-1, keepdims=True)
    nxt = xy + vel * dt
    over = nxt > bound
    under = nxt < -bound
    nxt = jnp.where(over, 2 * bound - nxt, jnp.where(under, -2 * bound - nxt, nxt))
    vel = jnp.where(over | under, -vel, vel)
    return jnp.where(moving, nxt, xy), vel
