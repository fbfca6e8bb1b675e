"""Configuration of the navigation scenes: robot, arena, obstacles, lidar, reward.

Everything that sets a shape or a count (beams, obstacles, substeps) is read once when the
env is built, so changing it means a new env (and a new compile). The values are plain Python
numbers baked into the jitted step.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

Weighting = Literal["fixed", "adaptive"]


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """A TurtleBot3-Burger-scale differential-drive base (datasheet numbers)."""

    wheel_radius: float = 0.033
    """Wheel radius in metres (must match envs/assets/diffdrive_arena.xml)."""
    track: float = 0.16
    """Distance between the two wheels in metres (must match the MJCF)."""
    max_linear_speed: float = 0.22
    """Linear speed commanded by action[0] = 1, in m/s."""
    max_angular_speed: float = 2.84
    """Yaw rate commanded by action[1] = 1, in rad/s."""
    collision_radius: float = 0.09
    """Radius of the chassis collision sphere in metres; also the clearance offset of d_obs."""


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward terms of paper section 3.1 and their weighting.

    total = w1 * dis_scale * r_dis + w2 * r_obs + w3 * smo_scale * r_smo
            + goal_bonus * success - collision_penalty * collision
    with r_dis = d_pre - d_cur, r_obs = -obstacle_penalty if d_obs < d_safe else
    obstacle_lambda * d_obs, r_smo = -|a_t - a_{t-1}|^2. See docs/reward.md.
    """

    weighting: Weighting = "fixed"
    """'fixed' uses (w1, w2, w3) below; 'adaptive' moves them with density and goal proximity."""
    w1: float = 0.5
    """Fixed weight of the distance term."""
    w2: float = 0.3
    """Fixed weight of the obstacle term."""
    w3: float = 0.2
    """Fixed weight of the smoothness term."""
    w1_range: tuple[float, float] = (0.4, 0.55)
    """Adaptive w1 goes from the first value (goal far) to the second (at the goal)."""
    w2_range: tuple[float, float] = (0.2, 0.35)
    """Adaptive w2 goes from the first value (nothing near) to the second (all beams blocked)."""
    density_radius: float = 1.0
    """A beam shorter than this (metres) counts toward the local obstacle density."""
    proximity_radius: float = 1.5
    """Goal proximity is 1 - d_goal / proximity_radius, clipped to [0, 1]."""
    d_safe: float = 0.5
    """Safe clearance d_safe in metres (paper Table 1: 0.5 m)."""
    obstacle_penalty: float = 1.0
    """R_collide of r_obs: the per-step penalty inside the safe distance."""
    obstacle_lambda: float = 0.1
    """lambda of r_obs: reward per metre of clearance outside the safe distance."""
    dis_scale: float = 1.0 / (0.22 * 0.1)
    """Scale of r_dis so that full speed straight at the goal gives about +1 per step."""
    smo_scale: float = 0.25
    """Scale of r_smo so that a full reversal of one action component costs about -1."""
    goal_bonus: float = 10.0
    """Reward on reaching the goal."""
    collision_penalty: float = 10.0
    """Penalty on a collision (subtracted)."""


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """One navigation scene. `default_config(name)` in envs/__init__.py gives the named ones."""

    name: str = "dynamic"
    arena_half_size: float = 2.0
    """The arena is the square [-h, h]^2 in metres, walled on four sides."""
    num_pillars: int = 6
    """Static obstacles (vertical capsules), redrawn at every reset."""
    pillar_radius: float = 0.12
    num_movers: int = 3
    """Moving obstacles (mocap capsules at constant velocity, bouncing off the walls)."""
    mover_radius: float = 0.15
    mover_speed: tuple[float, float] = (0.05, 0.15)
    """Speed range of the movers in m/s, drawn per mover at reset."""
    min_goal_distance: float = 1.5
    """Start and goal are at least this far apart (metres)."""
    goal_radius: float = 0.2
    """Success when the robot centre is within this distance of the goal."""
    start_clearance: float = 0.3
    """Free space around start and goal (surface to surface, metres) that obstacles keep."""
    mover_start_clearance: float = 1.0
    """Movers start at least this far (surface to surface) from the robot."""
    num_lidar_beams: int = 24
    lidar_range: float = 3.5
    """Max range of the lidar in metres (the TurtleBot3 LDS-01 reads 3.5 m)."""
    lidar_noise_std: float = 0.0
    """Standard deviation of additive Gaussian range noise in metres."""
    lidar_frames: int = 1
    """Lidar scans in the observation: the current one (the paper's observation) and, from 2,
    the `lidar_frames - 1` scans of the control steps before it, appended at the end of the
    observation (so that a policy can see how the movers move)."""
    episode_length: int = 300
    """Control steps before truncation."""
    control_dt: float = 0.1
    """Seconds per control step."""
    sim_dt: float = 0.025
    """Physics timestep; control_dt / sim_dt substeps are taken per control step."""
    solver_iterations: int = 4
    """Newton solver iterations per physics step (MuJoCo's opt.iterations; batched, the loop
    runs until the slowest env of the batch converges or this many)."""
    solver_ls_iterations: int = 4
    """Line-search iterations per solver iteration (opt.ls_iterations). Batched, every one of
    them runs (MJX's line search is a scan whose finished iterations compute and discard); 4
    give the trajectories of 8 up to float rounding, 3 do not (docs/lab/benchmarks.md)."""
    physics_impl: Literal["jax", "warp"] = "jax"
    """MJX back end of the physics step: "jax" (MJX's JAX implementation) or "warp" (MuJoCo
    Warp through MJX, needing warp-lang: pip install -e ".[warp]"; its CPU back end runs
    too). The lidar and the collision checks run on JAX either way: they read the obstacle
    model, not the physics data. Warp takes no per-episode friction or mass
    (friction_range, mass_range)."""
    obstacle_contacts: bool = False
    """Simulate the chassis's contacts with walls and obstacles (their forces). A collision ends
    the episode at the end of the control step in which it begins, so these forces would act
    only within that last step. Off, the solver has only the wheel and caster contacts with
    the floor; collisions are detected from the same sphere-plane and sphere-capsule distances
    (envs.nav_env.chassis_clearance) either way."""
    discrete_linear: tuple[float, ...] = (0.0, 0.5, 1.0)
    """Linear commands of the discrete action set (forward only: the goal is always ahead of
    some heading, and turning in place covers what backing up would)."""
    discrete_angular: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    """Angular commands of the discrete action set; 3 x 5 = 15 actions by default."""
    layout_candidates: int = 16
    """Rejection-sampling candidates per placed object (the first feasible one is kept)."""
    # Sim-to-real settings (docs/sim2real.md): each off by default; on, it changes what the
    # policy observes or how its commands act, never the reward or the collision checks.
    lidar_dropout: float = 0.0
    """Probability that a beam returns nothing on a control step (it reads the max range);
    drawn per beam and step. The reward's clearance and density read the beams before they
    drop."""
    lidar_angle_offset: float = 0.0
    """Largest angular offset of the scan in radians (a sensor mounted turned): each episode
    draws one offset uniformly from [-x, x] and casts every beam that far from its nominal
    angle, while the policy reads the beams in their nominal order."""
    action_latency: int = 0
    """Control steps between the policy's action and the wheels receiving it (the first k
    steps of an episode command a stop)."""
    wheel_noise_std: float = 0.0
    """Standard deviation of Gaussian noise on each wheel's speed command, as a fraction of
    the top wheel speed (max_linear_speed / wheel_radius); drawn per wheel and step."""
    friction_range: tuple[float, float] = (1.0, 1.0)
    """Each episode scales the sliding friction of the wheels and caster (whose contacts with
    the floor take their friction) by a factor drawn uniformly from this range."""
    mass_range: tuple[float, float] = (1.0, 1.0)
    """Each episode scales the chassis body's mass and inertia by a factor drawn uniformly from
    this range."""
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)

    @property
    def n_substeps(self) -> int:
        return int(round(self.control_dt / self.sim_dt))

    @property
    def num_obstacles(self) -> int:
        return self.num_pillars + self.num_movers

    @property
    def randomizes_physics(self) -> bool:
        """Whether episodes draw their own wheel friction or chassis mass."""
        return self.friction_range != (1.0, 1.0) or self.mass_range != (1.0, 1.0)

    @property
    def sim2real_settings(self) -> dict:
        """The sim-to-real settings that differ from their off value, by name."""
        off = SceneConfig()
        return {
            key: getattr(self, key)
            for key in SIM2REAL_FIELDS
            if getattr(self, key) != getattr(off, key)
        }

    def replace(self, **changes) -> SceneConfig:
        return dataclasses.replace(self, **changes)

    def validate(self) -> SceneConfig:
        """Raises ValueError naming the first offending value; returns self."""
        positive = {
            "arena_half_size": self.arena_half_size,
            "pillar_radius": self.pillar_radius,
            "mover_radius": self.mover_radius,
            "goal_radius": self.goal_radius,
            "lidar_range": self.lidar_range,
            "episode_length": self.episode_length,
            "control_dt": self.control_dt,
            "sim_dt": self.sim_dt,
            "layout_candidates": self.layout_candidates,
            "solver_iterations": self.solver_iterations,
            "solver_ls_iterations": self.solver_ls_iterations,
        }
        for key, value in positive.items():
            if not value > 0:
                raise ValueError(f"{key} must be positive, got {value!r}")
        for key in ("num_pillars", "num_movers", "min_goal_distance", "lidar_noise_std"):
            if getattr(self, key) < 0:
                raise ValueError(f"{key} must be non-negative, got {getattr(self, key)!r}")
        if not 1 <= self.num_lidar_beams <= 360:
            raise ValueError(f"num_lidar_beams must be in [1, 360], got {self.num_lidar_beams!r}")
        if not 1 <= self.lidar_frames <= 8:
            raise ValueError(f"lidar_frames must be in [1, 8], got {self.lidar_frames!r}")
        for key in ("discrete_linear", "discrete_angular"):
            values = getattr(self, key)
            if not values or any(abs(v) > 1 for v in values):
                raise ValueError(f"{key} must be a non-empty tuple in [-1, 1], got {values!r}")
        lo, hi = self.mover_speed
        if not 0 <= lo <= hi:
            raise ValueError(f"mover_speed must be 0 <= low <= high, got {self.mover_speed!r}")
        if abs(self.n_substeps * self.sim_dt - self.control_dt) > 1e-9 or self.n_substeps < 1:
            raise ValueError(
                f"control_dt ({self.control_dt}) must be a whole multiple of sim_dt ({self.sim_dt})"
            )
        spawn_half = self.arena_half_size - self.robot.collision_radius - self.start_clearance
        if spawn_half <= 0 or 2 * math.sqrt(2) * spawn_half < self.min_goal_distance:
            raise ValueError(
                f"arena_half_size={self.arena_half_size} is too small for "
                f"min_goal_distance={self.min_goal_distance}"
            )
        self._validate_obstacle_fit()
        self._validate_reward()
        self._validate_sim2real()
        self._validate_physics_impl()
        return self

    def _validate_physics_impl(self) -> None:
        if self.physics_impl not in ("jax", "warp"):
            raise ValueError(f"physics_impl must be 'jax' or 'warp', got {self.physics_impl!r}")
        if self.physics_impl == "warp" and self.randomizes_physics:
            raise ValueError(
                "physics_impl='warp' takes no friction_range or mass_range (the per-episode "
                f"physics model is a JAX-back-end feature), got friction_range="
                f"{self.friction_range}, mass_range={self.mass_range}"
            )

    def _validate_sim2real(self) -> None:
        if not 0 <= self.lidar_dropout < 1:
            raise ValueError(f"lidar_dropout must be in [0, 1), got {self.lidar_dropout!r}")
        if not 0 <= self.lidar_angle_offset <= math.pi:
            raise ValueError(
                f"lidar_angle_offset must be in [0, pi] radians, got {self.lidar_angle_offset!r}"
            )
        if not isinstance(self.action_latency, int) or not 0 <= self.action_latency <= 10:
            raise ValueError(
                f"action_latency must be a whole number of steps in [0, 10], got "
                f"{self.action_latency!r}"
            )
        if not self.wheel_noise_std >= 0:
            raise ValueError(f"wheel_noise_std must be non-negative, got {self.wheel_noise_std!r}")
        for key in ("friction_range", "mass_range"):
            value = getattr(self, key)
            if len(value) != 2 or not 0 < value[0] <= value[1] or not math.isfinite(value[1]):
                raise ValueError(f"{key} must be (low, high) with 0 < low <= high, got {value!r}")

    def _validate_obstacle_fit(self) -> None:
        passage = 2 * self.robot.collision_radius + 0.1
        keep_out = self.pillar_radius + passage
        free_half = self.arena_half_size - keep_out
        if self.num_pillars and free_half <= 0:
            raise ValueError(
                f"pillar_radius={self.pillar_radius} does not fit in "
                f"arena_half_size={self.arena_half_size}"
            )
        # Each pillar keeps a disc of radius (pillar_radius + passage / 2) free of other pillars;
        # demand that the discs, with start and goal, fill at most half of the arena.
        disc = math.pi * (self.pillar_radius + passage / 2) ** 2
        reserved = 2 * math.pi * (self.robot.collision_radius + self.start_clearance) ** 2
        area = (2 * self.arena_half_size) ** 2
        if self.num_pillars * disc + reserved > 0.5 * area:
            raise ValueError(
                f"num_pillars={self.num_pillars} of radius {self.pillar_radius} cannot fit "
                f"in an arena of half size {self.arena_half_size}"
            )
        if self.num_movers and self.arena_half_size <= self.mover_radius:
            raise ValueError(f"mover_radius={self.mover_radius} does not fit in the arena")

    def _validate_reward(self) -> None:
        r = self.reward
        if r.weighting not in ("fixed", "adaptive"):
            raise ValueError(f"reward.weighting must be 'fixed' or 'adaptive', got {r.weighting!r}")
        if min(r.w1, r.w2, r.w3) < 0 or abs(r.w1 + r.w2 + r.w3 - 1) > 1e-6:
            raise ValueError(f"fixed weights must be >= 0 and sum to 1, got {(r.w1, r.w2, r.w3)!r}")
        for key in ("w1_range", "w2_range"):
            lo, hi = getattr(r, key)
            if not 0 <= lo <= hi <= 1:
                raise ValueError(
                    f"reward.{key} must satisfy 0 <= low <= high <= 1, got {(lo, hi)!r}"
                )
        if r.w1_range[1] + r.w2_range[1] > 1:
            raise ValueError(
                f"reward.w1_range[1] + reward.w2_range[1] must be <= 1 so that w3 >= 0, got "
                f"{r.w1_range[1]} + {r.w2_range[1]}"
            )
        for key in ("d_safe", "density_radius", "proximity_radius"):
            if not getattr(r, key) > 0:
                raise ValueError(f"reward.{key} must be positive, got {getattr(r, key)!r}")


SIM2REAL_FIELDS = (
    "lidar_noise_std", "lidar_dropout", "lidar_angle_offset", "action_latency",
    "wheel_noise_std", "friction_range", "mass_range",
)  # fmt: skip
"""The SceneConfig fields that model the gap to a real robot; eval.py --set takes these."""

SIM2REAL = dict(
    lidar_noise_std=0.02,
    lidar_dropout=0.05,
    lidar_angle_offset=0.05,
    action_latency=1,
    wheel_noise_std=0.05,
    friction_range=(0.6, 1.2),
    mass_range=(0.8, 1.3),
)
"""The mix `train.py --sim2real` trains under (docs/sim2real.md says why each value)."""


def parse_settings(pairs) -> dict:
    """{field: value} from KEY=VALUE strings of sim-to-real settings (a range as LOW,HIGH);
    a ValueError names the first pair that is not one. The values are checked against the
    field's type here and against its bounds by SceneConfig.validate."""
    settings = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in SIM2REAL_FIELDS:
            keys = ", ".join(SIM2REAL_FIELDS)
            raise ValueError(f"unknown setting {pair!r}: use KEY=VALUE, KEY one of {keys}")
        settings[key] = _setting_value(key, text)
    return settings


def _setting_value(key: str, text: str):
    example = getattr(SceneConfig(), key)
    try:
        if isinstance(example, tuple):
            value = tuple(float(v) for v in text.strip("()[] ").split(","))
            if len(value) != 2:
                raise ValueError
            return value
        if isinstance(example, int):
            number = float(text)
            if number != int(number):
                raise ValueError
            return int(number)
        value = float(text)
        if not math.isfinite(value):
            raise ValueError
        return value
    except ValueError:
        kind = "LOW,HIGH" if isinstance(example, tuple) else type(example).__name__
        raise ValueError(f"{key} must be {kind}, got {text!r}") from None


def with_settings(cfg: SceneConfig, settings: dict) -> SceneConfig:
    """`cfg` with the sim-to-real `settings` (as parse_settings or a config.json gives them)."""
    if not settings:
        return cfg
    unknown = set(settings) - set(SIM2REAL_FIELDS)
    if unknown:
        raise ValueError(f"unknown sim-to-real setting {sorted(unknown)[0]!r}")
    fixed = {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in settings.items()}
    return cfg.replace(**fixed)
