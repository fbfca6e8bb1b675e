"""Builds the MuJoCo models of a scene: the whole scene (the robot MJCF plus walls, obstacles
and goal marker), the robot alone that the physics steps, the walls and obstacles alone that
the lidar sees."""

from __future__ import annotations

import dataclasses
import pathlib

import mujoco
import numpy as np

from envs.config import SceneConfig

ASSET = pathlib.Path(__file__).parent / "assets" / "diffdrive_arena.xml"

OBSTACLE_GROUP = 1
ROBOT_GROUP = 2
MARKER_GROUP = 3
OBSTACLE_HEIGHT = 0.5
WALL_HEIGHT = 0.3
# Parking spot for obstacles that found no feasible place: outside the walls, where the robot
# cannot reach them and the lidar hits the wall first.
PARK_OFFSET = 1.0


@dataclasses.dataclass(frozen=True)
class SceneIds:
    """Indices into a compiled model that the env needs; a part the model lacks has none."""

    chassis_body: int
    chassis_geom: int
    lidar_site: int
    root_qpos: int
    root_qvel: int
    obstacle_mocap: np.ndarray
    """mocap index of each obstacle, pillars first, then movers."""
    goal_mocap: int
    wall_geoms: np.ndarray
    """The four wall planes."""
    obstacle_geoms: np.ndarray
    """The obstacle capsules, in obstacle_mocap's order."""

    @classmethod
    def of(cls, model: mujoco.MjModel, cfg: SceneConfig) -> SceneIds:
        def geoms(names):
            return np.array([model.geom(n).id for n in names if _has(model.geom, n)], np.int32)

        def body(name):
            return model.body(name).id if _has(model.body, name) else -1

        robot = _has(model.body, "chassis")
        root = model.joint("root") if robot else None
        obstacles = [b for b in map(body, _obstacle_names(cfg)) if b >= 0]
        goal = body("goal")
        return cls(
            chassis_body=body("chassis"),
            chassis_geom=model.geom("chassis").id if robot else -1,
            lidar_site=model.site("lidar").id if robot else -1,
            root_qpos=int(root.qposadr[0]) if robot else -1,
            root_qvel=int(root.dofadr[0]) if robot else -1,
            obstacle_mocap=np.array([model.body_mocapid[b] for b in obstacles], dtype=np.int32),
            goal_mocap=int(model.body_mocapid[goal]) if goal >= 0 else -1,
            wall_geoms=geoms(WALL_NAMES),
            obstacle_geoms=geoms(_obstacle_names(cfg)),
        )


WALL_NAMES = ("wall_px", "wall_nx", "wall_py", "wall_ny")


def build_model(cfg: SceneConfig) -> tuple[mujoco.MjModel, SceneIds]:
    """Returns the compiled model of the whole scene of `cfg` (robot, walls, obstacles on mocap
    bodies, goal marker) and its ids: what is rendered, and what the physics steps when the
    chassis's obstacle contacts are on."""
    spec = _robot_spec(cfg)
    _add_walls(spec, cfg)
    for name, radius, rgba, park_xy in _obstacle_kinds(cfg):
        body = spec.worldbody.add_body()
        body.name = name
        body.mocap = True
        _add_obstacle(body, name, radius, rgba, park_xy)

    goal = spec.worldbody.add_body()
    goal.name = "goal"
    goal.mocap = True
    marker = goal.add_geom()
    marker.name = "goal"
    marker.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    marker.size = [cfg.goal_radius, 0.002, 0]
    marker.rgba = [0.1, 0.8, 0.2, 0.6]
    marker.group = MARKER_GROUP
    marker.contype = 0
    marker.conaffinity = 0

    model = spec.compile()
    return model, SceneIds.of(model, cfg)


def build_physics_model(cfg: SceneConfig) -> tuple[mujoco.MjModel, SceneIds]:
    """The model whose state the env steps, and its ids. With the chassis's obstacle contacts
    off (the default) that is the robot on the floor alone: walls and obstacles exert no force
    on it then, so leaving their bodies and geoms out changes no trajectory
    (tests/test_env.py) and halves the state `mjx.step` carries. With them on, the whole
    scene."""
    if cfg.obstacle_contacts:
        return build_model(cfg)
    model = _robot_spec(cfg).compile()
    return model, SceneIds.of(model, cfg)


def build_obstacle_model(cfg: SceneConfig) -> tuple[mujoco.MjModel, SceneIds]:
    """The walls and obstacles alone, as world geoms (walls first, then the obstacles in layout
    order), and their ids: the geoms the lidar can hit and the chassis can touch. The env moves
    the obstacles by setting their poses in this model's data (NavEnv.obstacle_data)."""
    spec = mujoco.MjSpec()
    spec.add_material().name = "lidar"  # mjx.ray indexes mat_rgba, which must not be empty
    _add_walls(spec, cfg)
    for name, radius, rgba, park_xy in _obstacle_kinds(cfg):
        _add_obstacle(spec.worldbody, name, radius, rgba, park_xy)
    model = spec.compile()
    return model, SceneIds.of(model, cfg)


def _robot_spec(cfg: SceneConfig) -> mujoco.MjSpec:
    """The asset (robot and floor) with the scene's physics options."""
    spec = mujoco.MjSpec.from_file(str(ASSET))
    spec.option.timestep = cfg.sim_dt
    spec.option.iterations = cfg.solver_iterations
    spec.option.ls_iterations = cfg.solver_ls_iterations
    if not cfg.obstacle_contacts:  # the chassis proxy stays, for the collision distances
        spec.geom("chassis").contype = 0
    return spec


def _add_walls(spec: mujoco.MjSpec, cfg: SceneConfig) -> None:
    """Four inward-facing planes: plane-sphere contacts are the cheapest there are."""
    h = cfg.arena_half_size
    walls = (
        ([h, 0, WALL_HEIGHT / 2], [-1, 0, 0]),
        ([-h, 0, WALL_HEIGHT / 2], [1, 0, 0]),
        ([0, h, WALL_HEIGHT / 2], [0, -1, 0]),
        ([0, -h, WALL_HEIGHT / 2], [0, 1, 0]),
    )
    for name, (pos, normal) in zip(WALL_NAMES, walls, strict=True):
        geom = spec.worldbody.add_geom()
        geom.name = name
        geom.type = mujoco.mjtGeom.mjGEOM_PLANE
        # after the rotation, local x runs along the wall for y-walls and up for x-walls
        geom.size = [WALL_HEIGHT / 2, h, 0.05] if normal[0] else [h, WALL_HEIGHT / 2, 0.05]
        geom.pos = pos
        geom.quat = _quat_z_to(normal)
        _obstacle_geom(geom, rgba=[0.55, 0.45, 0.35, 1])


def _obstacle_kinds(cfg: SceneConfig) -> list[tuple[str, float, list[float], list[float]]]:
    """(name, radius, colour, parking spot) of each obstacle, pillars first. Parked outside the
    walls, each at its own spot, where the robot cannot reach them and the lidar hits the wall
    first."""
    kinds = [("pillar", cfg.pillar_radius, [0.8, 0.3, 0.2, 1])] * cfg.num_pillars
    kinds += [("mover", cfg.mover_radius, [0.2, 0.5, 0.9, 1])] * cfg.num_movers
    park = cfg.arena_half_size + PARK_OFFSET
    return [
        (f"{kind}_{i}", radius, rgba, [park + i, park])
        for i, (kind, radius, rgba) in enumerate(kinds)
    ]


def _obstacle_names(cfg: SceneConfig) -> list[str]:
    return [name for name, *_ in _obstacle_kinds(cfg)]


def _add_obstacle(parent, name: str, radius: float, rgba, park_xy) -> None:
    """A vertical capsule standing on the floor, in a mocap body (`parent` a body) or as a world
    geom (`parent` the world body), parked at `park_xy` until a layout places it."""
    height = OBSTACLE_HEIGHT / 2 + radius
    if parent.mocap:  # the body moves, the geom sits in it
        parent.pos, pos = [*park_xy, 0], [0, 0, height]
    else:
        pos = [*park_xy, height]
    geom = parent.add_geom()
    geom.name = name
    geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    geom.size = [radius, OBSTACLE_HEIGHT / 2, 0]
    geom.pos = pos
    _obstacle_geom(geom, rgba=rgba)


def _has(find, name: str) -> bool:
    """Whether a model's `find` (model.body, model.geom) knows `name`."""
    try:
        find(name)
    except KeyError:
        return False
    return True


def _obstacle_geom(geom, rgba) -> None:
    geom.rgba = rgba
    geom.group = OBSTACLE_GROUP
    geom.contype = 0
    geom.conaffinity = 2
    geom.condim = 3


def _quat_z_to(normal) -> list[float]:
    """Quaternion rotating +z onto the unit vector `normal` (a horizontal axis here)."""
    z = np.array([0.0, 0.0, 1.0])
    n = np.asarray(normal, dtype=float)
    axis = np.cross(z, n)
    axis /= np.linalg.norm(axis)
    half = np.arccos(np.clip(z @ n, -1, 1)) / 2
    return [float(np.cos(half)), *(np.sin(half) * axis).tolist()]
