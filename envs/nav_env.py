"""The MJX navigation env: a differential-drive robot reaching a goal among obstacles.

Implements brax's `Env` interface on MJX directly. One env is one robot; batch with
`jax.vmap(env.reset)` and `jax.vmap(env.step)`, and wrap with `envs.wrappers.AutoReset` for
rollouts that run through episode ends.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs import base as brax_base
from flax import struct
from mujoco import mjx

from envs import reward as reward_lib
from envs.config import SceneConfig
from envs.layout import Layout, advance_movers, sample_layout
from envs.scene import (
    OBSTACLE_GROUP,
    build_model,
    build_obstacle_model,
    build_physics_model,
)

LIDAR_GEOMGROUP = tuple(int(g == OBSTACLE_GROUP) for g in range(6))

OUTCOMES = ("success", "collision", "timeout")
"""How an episode ends (exactly one is 1 on its last step): the metrics every summary counts."""
METRICS = (*OUTCOMES, "distance_to_goal", "path_length", "d_obs", "density", "proximity",
           "parked", *reward_lib.TERM_KEYS, *reward_lib.WEIGHT_KEYS)  # fmt: skip
"""The env's per-step metrics (`state.metrics`), declared once."""


@struct.dataclass
class State(brax_base.State):
    """brax's State with termination and truncation kept apart (`done` is their union)."""

    terminated: jax.Array = None
    truncated: jax.Array = None


def yaw_of(quat: jax.Array) -> jax.Array:
    """Heading (rotation about world z) of a (w, x, y, z) quaternion."""
    w, x, y, z = quat
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def cast_lidar(
    m: mjx.Model, d: mjx.Data, origin: jax.Array, rot: jax.Array, angles: jax.Array, max_range
) -> jax.Array:
    """Ranges of horizontal beams at `angles` (in the frame `rot`) against walls and obstacles.

    Robot geoms (group 2), the floor (group 0) and the goal marker (group 3) are not seen.
    A beam that hits nothing within `max_range` reads `max_range`.
    """
    local = jnp.stack([jnp.cos(angles), jnp.sin(angles), jnp.zeros_like(angles)], axis=-1)
    dirs = local @ rot.T
    dist, _ = jax.vmap(lambda v: mjx.ray(m, d, origin, v, geomgroup=LIDAR_GEOMGROUP))(dirs)
    return jnp.where(dist < 0, max_range, jnp.minimum(dist, max_range))


def chassis_clearance(
    centre: jax.Array,
    radius: float,
    m: mujoco.MjModel,
    d: mjx.Data,
    planes: np.ndarray,
    capsules: np.ndarray,
) -> jax.Array:
    """Signed distances from the chassis sphere (`centre`, `radius`) to the `planes` (walls) and
    `capsules` (obstacles) of model `m`, as MuJoCo's sphere-plane and sphere-capsule contacts
    measure them (negative: overlapping), read from the geom poses in `d`."""
    normal = d.geom_xmat[planes][:, :, 2]
    to_planes = jnp.sum(normal * (centre - d.geom_xpos[planes]), axis=-1) - radius
    axis, mid = d.geom_xmat[capsules][:, :, 2], d.geom_xpos[capsules]
    half = jnp.asarray(m.geom_size[capsules, 1], jnp.float32)
    along = jnp.clip(jnp.sum(axis * (centre - mid), axis=-1), -half, half)
    nearest = mid + along[:, None] * axis
    to_capsules = jnp.linalg.norm(centre - nearest, axis=-1) - radius - m.geom_size[capsules, 0]
    return jnp.concatenate([to_planes, to_capsules])


WARP_CONTACTS_PER_GEOM = 4
"""Contacts MuJoCo Warp makes room for per colliding geom of one env (naconmax): a box or a
cylinder on a plane makes up to 4; the physics model has a few such geoms."""


def physics_model_and_data(
    mj_model: mujoco.MjModel, impl: str, batch_size: int | None = None
) -> tuple[mjx.Model, mjx.Data]:
    """The MJX model and one env's initial data of `mj_model` on back end `impl` ("jax" or
    "warp"). Warp allocates the contacts of every env of the batch in one buffer, up front:
    room for each geom that collides (WARP_CONTACTS_PER_GEOM) in each of `batch_size` envs."""
    if impl == "jax":
        model = mjx.put_model(mj_model)
        return model, mjx.make_data(model)
    if batch_size is None or batch_size < 1:
        raise ValueError(
            "physics_impl='warp' needs the batch size when the env is built, "
            f"NavEnv(cfg, batch_size=N): MuJoCo Warp allocates every env's contacts up front "
            f"(got batch_size={batch_size!r})"
        )
    try:
        model = mjx.put_model(mj_model, impl="warp")
        from mujoco.mjx.third_party import mujoco_warp
    except (ImportError, RuntimeError) as err:
        raise RuntimeError(
            f"physics_impl='warp' needs MuJoCo Warp (pip install -e \".[warp]\"): {err}"
        ) from err
    # the solver's iteration limits are the scene's choice (solver_iterations): no warning
    # each step when a step reaches them, as MJX's JAX back end gives none
    limits = mujoco_warp.OverflowType.ITERATIONS | mujoco_warp.OverflowType.LS_ITERATIONS
    option = model.opt._impl.replace(warn_overflow=int(model.opt._impl.warn_overflow & ~limits))
    model = model.replace(opt=model.opt.replace(_impl=option))
    colliding = int(np.sum((mj_model.geom_contype != 0) | (mj_model.geom_conaffinity != 0)))
    contacts = WARP_CONTACTS_PER_GEOM * max(colliding, 1)  # one env's
    # constraint rows of one env: a pyramidal cone has 2 (condim - 1) per contact
    rows = contacts * 2 * max(int(mj_model.geom_condim.max()) - 1, 1) + mj_model.nv
    data = mjx.make_data(mj_model, impl="warp", naconmax=contacts * batch_size, njmax=rows)
    return model, data


class NavEnv(brax_base.Env):
    """Goal reaching among static pillars and moving obstacles (see docs/env.md)."""

    def __init__(self, cfg: SceneConfig, batch_size: int | None = None):
        """`batch_size`: the envs stepped together (vmapped), needed by physics_impl="warp"
        only, which allocates their contacts up front."""
        self.cfg = cfg.validate()
        self.mj_model, self.ids = build_physics_model(cfg)
        """The model `pipeline_state` belongs to: the robot on the floor, unless the chassis's
        obstacle contacts are on (then the whole scene). Obstacles and goal live in `info`."""
        self.mjx_model, self._data0 = physics_model_and_data(
            self.mj_model, cfg.physics_impl, batch_size
        )
        self.scene_model, self.scene_ids = build_model(cfg)
        """The whole scene (robot, walls, obstacles, goal marker), for `scene_data`."""
        self.obstacle_model, self.obstacle_ids = build_obstacle_model(cfg)
        """Walls and obstacles alone: what the lidar casts against and the chassis can touch."""
        self._obstacle_mjx = mjx.put_model(self.obstacle_model)
        posed = mujoco.MjData(self.obstacle_model)
        mujoco.mj_kinematics(self.obstacle_model, posed)  # the walls' poses, once
        self._obstacle_data0 = mjx.put_data(self.obstacle_model, posed)
        self._beam_angles = jnp.asarray(
            np.arange(cfg.num_lidar_beams) * 2 * np.pi / cfg.num_lidar_beams, dtype=jnp.float32
        )
        radii = [cfg.pillar_radius] * cfg.num_pillars + [cfg.mover_radius] * cfg.num_movers
        self._obstacle_radius = jnp.asarray(radii, dtype=jnp.float32).reshape(cfg.num_obstacles)
        self._floor_contact_geoms = np.array(
            [self.mj_model.geom(n).id for n in ("wheel_left", "wheel_right", "caster")], np.int32
        )
        lin, ang = np.meshgrid(cfg.discrete_linear, cfg.discrete_angular, indexing="ij")
        self.discrete_actions = jnp.asarray(np.stack([lin.ravel(), ang.ravel()], -1), jnp.float32)
        """(num_discrete_actions, 2) continuous actions that the discrete indices stand for."""

    # -- brax Env interface -------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        return self.cfg.num_lidar_beams * self.cfg.lidar_frames + 7

    @property
    def action_size(self) -> int:
        return 2

    @property
    def num_discrete_actions(self) -> int:
        return int(self.discrete_actions.shape[0])

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        """Starts an episode in a freshly drawn random layout."""
        rng, k_layout = jax.random.split(rng)
        return self.reset_to(rng, sample_layout(k_layout, self.cfg))

    def reset_to(self, rng: jax.Array, layout: Layout) -> State:
        """Starts an episode in the given layout (for tests, evaluation and rendering)."""
        rng, k_noise = jax.random.split(rng)
        episode = {}  # what this episode's sim-to-real settings drew (none when they are off)
        if self.cfg.lidar_angle_offset > 0 or self.cfg.randomizes_physics:
            rng, k_episode = jax.random.split(rng)
            episode = self._draw_episode(k_episode)
        half_yaw = layout.start_yaw / 2
        quat = jnp.stack([jnp.cos(half_yaw), 0.0, 0.0, jnp.sin(half_yaw)])
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        root = self.ids.root_qpos
        qpos = qpos.at[root : root + 2].set(layout.start_xy).at[root + 3 : root + 7].set(quat)
        data = self._with_obstacles(self._data0.replace(qpos=qpos), layout.obstacle_xy)
        if self.ids.goal_mocap >= 0:
            data = data.replace(
                mocap_pos=data.mocap_pos.at[self.ids.goal_mocap, :2].set(layout.goal_xy)
            )
        data = mjx.kinematics(self.mjx_model, data)

        zero_action = jnp.zeros(2)
        obs, sensed = self._observe(
            data, layout.obstacle_xy, layout.goal_xy, zero_action, k_noise,
            episode.get("lidar_offset"),
        )  # fmt: skip
        beams = self.cfg.num_lidar_beams  # no scans before the first: it stands for them
        obs = jnp.concatenate([obs, jnp.tile(obs[:beams], self.cfg.lidar_frames - 1)])
        d_goal = sensed["distance_to_goal"]
        info = {
            "rng": rng,
            "step": jnp.zeros((), jnp.int32),
            "goal_xy": layout.goal_xy,
            "obstacle_xy": layout.obstacle_xy,
            "obstacle_vel": layout.obstacle_vel,
            "prev_action": zero_action,
            "goal_distance": d_goal,
            "path_length": jnp.zeros(()),
            **episode,
        }
        if self.cfg.action_latency:
            info["action_queue"] = jnp.zeros((self.cfg.action_latency, 2))
        zero = jnp.zeros(())
        metrics = {key: zero for key in self.metric_names}
        metrics.update(distance_to_goal=d_goal, parked=layout.parked.astype(jnp.float32))
        false = jnp.zeros((), bool)
        return State(
            pipeline_state=data,
            obs=obs,
            reward=zero,
            done=false,
            metrics=metrics,
            info=info,
            terminated=false,
            truncated=false,
        )

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self.cfg
        info = state.info
        action = jnp.clip(action, -1.0, 1.0)
        data = state.pipeline_state
        ids = self.ids

        xy, vel = advance_movers(
            info["obstacle_xy"],
            info["obstacle_vel"],
            self._obstacle_radius,
            cfg.arena_half_size,
            cfg.control_dt,
        )
        rng = info["rng"]
        latency = {}
        commanded = action
        if cfg.action_latency:  # the wheels get the action of k steps ago
            queue = info["action_queue"]
            commanded = queue[0]
            latency["action_queue"] = jnp.concatenate([queue[1:], action[None]])
        ctrl = self.wheel_speeds(commanded)
        if cfg.wheel_noise_std > 0:
            rng, k_wheel = jax.random.split(rng)
            top = cfg.robot.max_linear_speed / cfg.robot.wheel_radius
            ctrl = ctrl + cfg.wheel_noise_std * top * jax.random.normal(k_wheel, (2,))
        data = self._with_obstacles(data.replace(ctrl=ctrl), xy)
        model = self.mjx_model
        if cfg.randomizes_physics:
            model = self._episode_model(info["physics_scale"])

        def substep(_, carry):
            data, hit = carry
            data = mjx.step(model, data)
            return data, hit | jnp.any(self.chassis_clearance(data, xy) < 0)

        data, collision = jax.lax.fori_loop(0, cfg.n_substeps, substep, (data, jnp.zeros((), bool)))

        rng, k_noise = jax.random.split(rng)
        obs, sensed = self._observe(
            data, xy, info["goal_xy"], action, k_noise, info.get("lidar_offset")
        )
        obs = self._with_history(obs, state.obs)
        d_cur = sensed["distance_to_goal"]
        success = (d_cur < cfg.goal_radius) & ~collision
        terminated = success | collision
        step = info["step"] + 1
        truncated = (step >= cfg.episode_length) & ~terminated

        rcfg = cfg.reward
        terms = reward_lib.reward_terms(
            rcfg, info["goal_distance"], d_cur, sensed["d_obs"], action, info["prev_action"],
            success, collision,
        )  # fmt: skip
        density = reward_lib.obstacle_density(rcfg, sensed["ranges"])
        proximity = reward_lib.goal_proximity(rcfg, d_cur)
        weights = reward_lib.reward_weights(rcfg, density, proximity)
        reward = reward_lib.total_reward(rcfg, terms, weights)

        robot_xy = data.qpos[ids.root_qpos : ids.root_qpos + 2]
        prev_xy = state.pipeline_state.qpos[ids.root_qpos : ids.root_qpos + 2]
        path_length = info["path_length"] + jnp.linalg.norm(robot_xy - prev_xy)
        metrics = {
            **state.metrics,  # keys that wrappers (brax's training wrappers) added are kept
            "success": success.astype(jnp.float32),
            "collision": collision.astype(jnp.float32),
            "timeout": truncated.astype(jnp.float32),
            "distance_to_goal": d_cur,
            "path_length": path_length,
            "d_obs": sensed["d_obs"],
            "density": density,
            "proximity": proximity,
            **{f"reward/{k}": terms[k] for k in reward_lib.TERMS},
            **{key: weights[i] for i, key in enumerate(reward_lib.WEIGHT_KEYS)},
        }
        info = {
            **info,
            "rng": rng,
            "step": step,
            "obstacle_xy": xy,
            "obstacle_vel": vel,
            "prev_action": action,
            "goal_distance": d_cur,
            "path_length": path_length,
            **latency,
        }
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=reward,
            done=terminated | truncated,
            metrics=metrics,
            info=info,
            terminated=terminated,
            truncated=truncated,
        )

    # -- pieces -------------------------------------------------------------------------------

    @property
    def metric_names(self) -> tuple[str, ...]:
        return METRICS

    def wheel_speeds(self, action: jax.Array) -> jax.Array:
        """Diff-drive inverse kinematics: (linear, angular) in [-1, 1]^2 to wheel rad/s."""
        robot = self.cfg.robot
        v = action[0] * robot.max_linear_speed
        w = action[1] * robot.max_angular_speed
        half_track = robot.track / 2
        return jnp.stack([v - w * half_track, v + w * half_track]) / robot.wheel_radius

    def robot_pose(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """(xy, yaw) of the chassis from the free joint."""
        root = self.ids.root_qpos
        return data.qpos[root : root + 2], yaw_of(data.qpos[root + 3 : root + 7])

    def obstacle_data(self, obstacle_xy: jax.Array) -> mjx.Data:
        """`obstacle_model`'s data with the obstacles standing at `obstacle_xy` (only the geom
        poses that the lidar and the collision check read are set)."""
        d = self._obstacle_data0
        geoms = self.obstacle_ids.obstacle_geoms
        return d.replace(geom_xpos=d.geom_xpos.at[geoms, :2].set(obstacle_xy))

    def lidar(self, data: mjx.Data, obstacle_xy: jax.Array, offset=None) -> jax.Array:
        """Noise-free ranges of all beams, in metres, from the robot in `data` among the
        obstacles at `obstacle_xy`; with `offset` (radians), every beam cast that far from its
        nominal angle."""
        site = self.ids.lidar_site
        angles = self._beam_angles if offset is None else self._beam_angles + offset
        return cast_lidar(
            self._obstacle_mjx,
            self.obstacle_data(obstacle_xy),
            data.site_xpos[site],
            data.site_xmat[site],
            angles,
            self.cfg.lidar_range,
        )

    def chassis_clearance(self, data: mjx.Data, obstacle_xy: jax.Array) -> jax.Array:
        """Signed distances of the chassis sphere in `data` to the walls, then to the obstacles
        at `obstacle_xy` (negative: a collision)."""
        chassis = self.ids.chassis_geom
        return chassis_clearance(
            data.geom_xpos[chassis],
            float(self.mj_model.geom_size[chassis, 0]),
            self.obstacle_model,
            self.obstacle_data(obstacle_xy),
            self.obstacle_ids.wall_geoms,
            self.obstacle_ids.obstacle_geoms,
        )

    def scene_data(self, state: State) -> mujoco.MjData:
        """The whole scene at the unbatched `state` as MuJoCo data of `scene_model`, poses
        computed: for rendering and for checks against MuJoCo itself."""
        m, ids = self.scene_model, self.scene_ids
        physics = jax.device_get(state.pipeline_state)
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = physics.qpos, physics.qvel
        d.mocap_pos[ids.obstacle_mocap, :2] = np.asarray(state.info["obstacle_xy"])
        d.mocap_pos[ids.goal_mocap, :2] = np.asarray(state.info["goal_xy"])
        mujoco.mj_kinematics(m, d)
        return d

    def _draw_episode(self, key: jax.Array) -> dict[str, jax.Array]:
        """An episode's draws of the sim-to-real settings: the scan's angular offset and the
        (friction, mass) scale factors, each only when its setting is on."""
        cfg = self.cfg
        k_offset, k_friction, k_mass = jax.random.split(key, 3)
        drawn = {}
        if cfg.lidar_angle_offset > 0:
            x = cfg.lidar_angle_offset
            drawn["lidar_offset"] = jax.random.uniform(k_offset, (), minval=-x, maxval=x)
        if cfg.randomizes_physics:
            friction = jax.random.uniform(k_friction, (), minval=cfg.friction_range[0],
                                          maxval=cfg.friction_range[1])  # fmt: skip
            mass = jax.random.uniform(k_mass, (), minval=cfg.mass_range[0],
                                      maxval=cfg.mass_range[1])  # fmt: skip
            drawn["physics_scale"] = jnp.stack([friction, mass])
        return drawn

    def _episode_model(self, scale: jax.Array) -> mjx.Model:
        """The physics model with the wheels' and caster's sliding friction times `scale[0]`
        and the chassis body's mass and inertia times `scale[1]` (batched under vmap, one
        model per env, as MuJoCo Playground's domain randomisation does)."""
        m, body = self.mjx_model, self.ids.chassis_body
        friction = jnp.asarray(m.geom_friction)
        friction = friction.at[self._floor_contact_geoms, 0].multiply(scale[0])
        mass = jnp.asarray(m.body_mass)
        extra = (scale[1] - 1) * mass[body]
        subtree = jnp.asarray(m.body_subtreemass).at[body].add(extra).at[0].add(extra)
        return m.replace(
            geom_friction=friction,
            body_mass=mass.at[body].multiply(scale[1]),
            body_inertia=jnp.asarray(m.body_inertia).at[body].multiply(scale[1]),
            body_subtreemass=subtree,
        )

    def _with_obstacles(self, data: mjx.Data, obstacle_xy: jax.Array) -> mjx.Data:
        """`data` with its obstacle bodies at `obstacle_xy`, where the physics model has them
        (obstacle contacts on)."""
        if not self.ids.obstacle_mocap.size:
            return data
        mocap = data.mocap_pos.at[self.ids.obstacle_mocap, :2].set(obstacle_xy)
        return data.replace(mocap_pos=mocap)

    def _with_history(self, obs: jax.Array, prev_obs: jax.Array) -> jax.Array:
        """`obs` (one scan) followed by the `lidar_frames - 1` latest scans of `prev_obs`: its
        own current scan, then the older ones it carries. Read back from the observation, the
        history adds nothing to the state."""
        beams, frames = self.cfg.num_lidar_beams, self.cfg.lidar_frames
        if frames == 1:
            return obs
        single = obs.shape[0]
        older = prev_obs[single : single + (frames - 2) * beams]
        return jnp.concatenate([obs, prev_obs[:beams], older])

    def _observe(
        self, data, obstacle_xy, goal_xy, action, key, lidar_offset=None
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        cfg = self.cfg
        ranges = self.lidar(data, obstacle_xy, lidar_offset)
        noisy = ranges
        if cfg.lidar_dropout > 0:
            key, k_drop = jax.random.split(key)
        if cfg.lidar_noise_std > 0:
            noise = cfg.lidar_noise_std * jax.random.normal(key, ranges.shape)
            noisy = jnp.clip(ranges + noise, 0.0, cfg.lidar_range)
        seen = noisy  # what the policy reads; the reward's clearance reads `noisy`
        if cfg.lidar_dropout > 0:
            dropped = jax.random.bernoulli(k_drop, cfg.lidar_dropout, ranges.shape)
            seen = jnp.where(dropped, cfg.lidar_range, noisy)
        xy, yaw = self.robot_pose(data)
        delta = goal_xy - xy
        d_goal = jnp.linalg.norm(delta)
        bearing = jnp.arctan2(delta[1], delta[0]) - yaw
        root = self.ids.root_qvel
        heading = jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
        speed = jnp.dot(data.qvel[root : root + 2], heading)
        yaw_rate = data.qvel[root + 5]
        obs = jnp.concatenate(
            [
                seen / cfg.lidar_range,
                jnp.stack(
                    [
                        d_goal / cfg.lidar_range,  # a constant: no arena size
                        jnp.sin(bearing),
                        jnp.cos(bearing),
                        speed / cfg.robot.max_linear_speed,
                        yaw_rate / cfg.robot.max_angular_speed,
                    ]
                ),
                action,
            ]
        )
        d_obs = jnp.maximum(jnp.min(noisy) - cfg.robot.collision_radius, 0.0)
        return obs, {"ranges": noisy, "distance_to_goal": d_goal, "d_obs": d_obs}
