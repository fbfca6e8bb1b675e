"""Builds the MuJoCo model of a scene: the robot MJCF plus walls, obstacles and goal marker."""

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
    """Indices into the compiled model that the env needs."""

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


def build_model(cfg: SceneConfig) -> tuple[mujoco.MjModel, SceneIds]:
    """Returns the compiled model of `cfg` and the ids the env uses."""
    spec = mujoco.MjSpec.from_file(str(ASSET))
    spec.option.timestep = cfg.sim_dt
    spec.option.iterations = cfg.solver_iterations
    spec.option.ls_iterations = cfg.solver_ls_iterations
    if not cfg.obstacle_contacts:  # the chassis proxy stays, for the collision distances
        spec.geom("chassis").contype = 0
    h = cfg.arena_half_size
    # Walls are four inward-facing planes: plane-sphere contacts are the cheapest there are.
    walls = {
        "wall_px": ([h, 0, WALL_HEIGHT / 2], [-1, 0, 0]),
        "wall_nx": ([-h, 0, WALL_HEIGHT / 2], [1, 0, 0]),
        "wall_py": ([0, h, WALL_HEIGHT / 2], [0, -1, 0]),
        "wall_ny": ([0, -h, WALL_HEIGHT / 2], [0, 1, 0]),
    }
    for name, (pos, normal) in walls.items():
        geom = spec.worldbody.add_geom()
        geom.name = name
        geom.type = mujoco.mjtGeom.mjGEOM_PLANE
        # after the rotation, local x runs along the wall for y-walls and up for x-walls
        geom.size = [WALL_HEIGHT / 2, h, 0.05] if normal[0] else [h, WALL_HEIGHT / 2, 0.05]
        geom.pos = pos
        geom.quat = _quat_z_to(normal)
        _obstacle_geom(geom, rgba=[0.55, 0.45, 0.35, 1])

    kinds = [("pillar", cfg.pillar_radius, [0.8, 0.3, 0.2, 1])] * cfg.num_pillars
    kinds += [("mover", cfg.mover_radius, [0.2, 0.5, 0.9, 1])] * cfg.num_movers
    for i, (kind, radius, rgba) in enumerate(kinds):
        body = spec.worldbody.add_body()
        body.name = f"{kind}_{i}"
        body.mocap = True
        body.pos = [h + PARK_OFFSET + i, h + PARK_OFFSET, 0]
        geom = body.add_geom()
        geom.name = f"{kind}_{i}"
        geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        geom.size = [radius, OBSTACLE_HEIGHT / 2, 0]
        geom.pos = [0, 0, OBSTACLE_HEIGHT / 2 + radius]
        _obstacle_geom(geom, rgba=rgba)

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
    obstacle_bodies = [model.body(f"{kind}_{i}").id for i, (kind, _, _) in enumerate(kinds)]
    root = model.joint("root")
    ids = SceneIds(
        chassis_body=model.body("chassis").id,
        chassis_geom=model.geom("chassis").id,
        lidar_site=model.site("lidar").id,
        root_qpos=int(root.qposadr[0]),
        root_qvel=int(root.dofadr[0]),
        obstacle_mocap=np.array([model.body_mocapid[b] for b in obstacle_bodies], dtype=np.int32),
        goal_mocap=int(model.body_mocapid[model.body("goal").id]),
        wall_geoms=np.array([model.geom(name).id for name in walls], dtype=np.int32),
        obstacle_geoms=np.array(
            [model.geom(f"{kind}_{i}").id for i, (kind, _, _) in enumerate(kinds)], dtype=np.int32
        ),
    )
    return model, ids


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
