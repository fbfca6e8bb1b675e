"""Rendering episodes of the navigation env to frames, GIF or MP4 (mujoco.Renderer).

Needs an OpenGL back end: set `MUJOCO_GL=egl` (a GPU machine) or `MUJOCO_GL=osmesa` (CPU; on
Debian or Ubuntu `apt-get install libosmesa6`) before MuJoCo is imported.

    frames = render_episode(env, policy, params, jax.random.PRNGKey(0))
    write_video(frames, "episode.gif", fps=1 / env.cfg.control_dt)
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Sequence

import jax
import mujoco
import numpy as np

from envs.nav_env import State


def top_camera(env, elevation: float = -70.0) -> mujoco.MjvCamera:
    """A free camera looking down at the arena centre from the south, framing the walls."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.0, 0.0, 0.0)
    cam.distance = 2.9 * env.cfg.arena_half_size
    cam.azimuth = 90.0
    cam.elevation = elevation
    return cam


def render_states(
    env, states: Sequence[State], width: int = 320, height: int = 320, camera=None
) -> np.ndarray:
    """RGB frames (T, height, width, 3) uint8 of unbatched env states of `env`."""
    camera = top_camera(env) if camera is None else camera
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1  # the goal marker is in group 3, hidden by default
    frames = []
    with mujoco.Renderer(env.scene_model, height=height, width=width) as renderer:
        for state in states:
            renderer.update_scene(env.scene_data(state), camera=camera, scene_option=option)
            frames.append(renderer.render().copy())
    return np.stack(frames)


def episode_states(
    env, policy: Callable, params, key: jax.Array, max_steps: int | None = None
) -> list[State]:
    """Env states of one episode of `policy` (deterministic) from a fresh layout of `env` (the
    raw env, no auto-reset), from the reset to the step that ends it."""
    max_steps = env.cfg.episode_length if max_steps is None else max_steps
    k_reset, key = jax.random.split(key)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    act = jax.jit(lambda p, obs, k: policy(p, obs[None], k, True)[0])
    states = [reset(k_reset)]
    for _ in range(max_steps):
        key, sub = jax.random.split(key)
        states.append(step(states[-1], act(params, states[-1].obs, sub)))
        if bool(states[-1].done):
            break
    return states


def render_episode(env, policy: Callable, params, key: jax.Array, **kwargs) -> np.ndarray:
    """Frames of one deterministic episode of `policy` (see `episode_states`)."""
    return render_states(env, episode_states(env, policy, params, key), **kwargs)


def plot_episodes(env, episodes: Sequence[Sequence[State]], path: str | pathlib.Path,
                  title: str = "", columns: int = 4) -> pathlib.Path:  # fmt: skip
    """Top-down pictures of episodes of `env` (each a list of unbatched states from its
    reset), side by side in one PNG: the walls, the pillars, each mover's track and final
    place, the robot's path with its heading every second, start and goal. Needs matplotlib;
    no OpenGL."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(columns, len(episodes))
    rows = -(-len(episodes) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.3 * rows), dpi=110,
                             squeeze=False)  # fmt: skip
    for ax in axes.flat[len(episodes) :]:
        ax.axis("off")
    for ax, states in zip(axes.flat, episodes, strict=False):
        _draw_episode(ax, env, states)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _draw_episode(ax, env, states: Sequence[State]) -> None:
    import matplotlib.pyplot as plt

    cfg = env.cfg
    poses = [jax.device_get(env.robot_pose(s.pipeline_state)) for s in states]
    xy = np.array([p[0] for p in poses])
    yaw = np.array([p[1] for p in poses])
    obstacles = np.array([jax.device_get(s.info["obstacle_xy"]) for s in states])
    goal = np.asarray(states[0].info["goal_xy"])
    h = cfg.arena_half_size
    ax.add_patch(plt.Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=2, color="0.3"))
    for i in range(cfg.num_obstacles):
        mover = i >= cfg.num_pillars
        radius = cfg.mover_radius if mover else cfg.pillar_radius
        colour = "tab:blue" if mover else "tab:red"
        if mover:
            ax.plot(obstacles[:, i, 0], obstacles[:, i, 1], color=colour, lw=1, alpha=0.4)
        ax.add_patch(plt.Circle(obstacles[-1, i], radius, color=colour, alpha=0.8))
    ax.add_patch(plt.Circle(goal, cfg.goal_radius, color="tab:green", alpha=0.5))
    ax.plot(xy[:, 0], xy[:, 1], color="black", lw=1.5)
    every = max(1, int(round(1.0 / cfg.control_dt)))
    ax.quiver(xy[::every, 0], xy[::every, 1], np.cos(yaw[::every]), np.sin(yaw[::every]),
              angles="xy", scale=30, width=0.005, color="black")  # fmt: skip
    ax.add_patch(plt.Circle(xy[-1], cfg.robot.collision_radius, fill=False, color="black"))
    ax.plot(*xy[0], "ko", ms=4)
    end = states[-1]
    outcome = ("reached the goal" if float(end.metrics["success"]) else
               "collided" if float(end.metrics["collision"]) else
               "timed out" if float(end.metrics["timeout"]) else "still driving")  # fmt: skip
    ax.set_title(f"{outcome} after {len(states) - 1} steps", fontsize=9)
    ax.set_xlim(-h - 0.1, h + 0.1)
    ax.set_ylim(-h - 0.1, h + 0.1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def random_policy(params, obs, key, deterministic=True):
    """Uniform random actions with the shared policy contract (for previews and baselines)."""
    return jax.random.uniform(key, (obs.shape[0], 2), minval=-1.0, maxval=1.0)


def write_video(frames: np.ndarray, path: str | pathlib.Path, fps: float = 10.0) -> pathlib.Path:
    """Writes frames as a GIF (pillow) or MP4 (needs the imageio-ffmpeg package)."""
    import imageio.v3 as iio

    path = pathlib.Path(path)
    frames = np.asarray(frames, np.uint8)
    if path.suffix == ".gif":
        iio.imwrite(path, frames, duration=1000.0 / fps, loop=0)
    elif path.suffix == ".mp4":
        try:
            iio.imwrite(path, frames, fps=fps, codec="libx264", plugin="FFMPEG")
        except (ImportError, ValueError) as err:
            raise RuntimeError(
                f"writing {path} needs ffmpeg: pip install imageio-ffmpeg ({err})"
            ) from err
    else:
        raise ValueError(f"unknown video format {path.suffix!r} for {path}; use .gif or .mp4")
    return path


def main() -> None:
    """`python -m envs.render --scene dynamic --out scene.png` (PNG: the first frame; GIF/MP4:
    an episode of uniformly random actions)."""
    import argparse

    import envs

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--size", type=int, default=320)
    parser.add_argument("--out", default="scene.png")
    args = parser.parse_args()
    env = envs.make(args.scene)
    key = jax.random.PRNGKey(args.seed)
    if args.out.endswith(".png"):
        import imageio.v3 as iio

        frames = render_states(env, [env.reset(key)], args.size, args.size)
        iio.imwrite(args.out, frames[0])
    else:
        frames = render_episode(env, random_policy, None, key, width=args.size, height=args.size)
        write_video(frames, args.out, fps=1.0 / env.cfg.control_dt)
    print(args.out)


if __name__ == "__main__":
    main()


__all__ = [
    "episode_states",
    "plot_episodes",
    "random_policy",
    "render_episode",
    "render_states",
    "top_camera",
    "write_video",
]
