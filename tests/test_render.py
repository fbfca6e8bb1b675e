"""Rendering to frames and GIF (skipped where no OpenGL back end can start)."""

import os
import pathlib
import subprocess
import sys

import pytest

SCRIPT = """
import sys, jax, numpy as np, imageio.v3 as iio
import envs
from envs import render
env = envs.make("empty")
states = render.episode_states(env, render.random_policy, None, jax.random.PRNGKey(0), max_steps=3)
frames = render.render_states(env, states, width=96, height=64)
render.write_video(frames, sys.argv[1], fps=10)
np.save(sys.argv[1] + ".npy", frames)
"""


def test_render_episode_to_gif(tmp_path):
    gif = tmp_path / "episode.gif"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"), "JAX_PLATFORMS": "cpu"}
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(gif)], capture_output=True, text=True, env=env,
        cwd=pathlib.Path(__file__).resolve().parents[1], timeout=600,
    )  # fmt: skip
    if result.returncode != 0:
        gl_missing = ("OSMesa", "EGL", "GLFW", "gl_context", "OpenGL", "libOSMesa", "GL")
        if any(word in result.stderr for word in gl_missing) and "Renderer" in result.stderr:
            pytest.skip(f"no OpenGL back end: {result.stderr.strip().splitlines()[-1]}")
        raise AssertionError(result.stderr[-3000:])
    import imageio.v3 as iio
    import numpy as np

    frames = np.load(str(gif) + ".npy")
    assert frames.shape == (4, 64, 96, 3) and frames.dtype == np.uint8  # reset + 3 steps
    green = (frames[..., 1] > 150) & (frames[..., 0] < 100) & (frames[..., 2] < 100)
    assert green[0].any(), "the goal marker is not drawn"
    assert frames.std() > 10  # not a blank image
    assert iio.imread(gif, index=None).shape[0] == 4
