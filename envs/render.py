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
    "random_policy",
    "render_episode",
    "render_states",
    "top_camera",
    "write_video",
]
