"""The command lines' JAX settings: set when unset, never over what the user chose; and the
CPU hang they avoid."""

import os
import pathlib
import subprocess
import sys

import pytest

from adasac_jax import runtime

ROOT = pathlib.Path(__file__).resolve().parents[1]

# JAX is imported first, as in a notebook: `import envs` must still add the flag in time. The
# physics steps the whole scene (obstacle contacts on): since 0.8 the default steps the robot
# alone, and that program no longer hangs without the flag (checked, 2026-12-17).
LOOPED_PHYSICS_AT_2048_ENVS = """
import jax
from mujoco import mjx
import envs
env = envs.make("dynamic", obstacle_contacts=True)
data = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), 2048)).pipeline_state
physics = jax.vmap(lambda d: jax.lax.scan(lambda d, _: (mjx.step(env.mjx_model, d), None), d,
                                          length=1)[0])
print(float(jax.jit(physics)(data).qpos.sum()))
"""


def test_defaults_fill_only_unset_variables():
    environ = {
        "XLA_PYTHON_CLIENT_PREALLOCATE": "true",
        "XLA_FLAGS": "--xla_dump_to=/tmp/x",
        "XDG_CACHE_HOME": "/tmp/cache",
    }
    applied = runtime.apply_defaults(environ)
    assert environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "true"  # the user's value stays
    assert environ["JAX_DEFAULT_MATMUL_PRECISION"] == "highest"
    assert environ["XLA_FLAGS"] == (
        "--xla_dump_to=/tmp/x --xla_gpu_triton_gemm_any=True"
        " --xla_cpu_enable_concurrency_optimized_scheduler=false"
    )
    assert environ["JAX_COMPILATION_CACHE_DIR"] == "/tmp/cache/adasac_jax/jax"
    assert set(applied) == {
        "JAX_DEFAULT_MATMUL_PRECISION",
        "JAX_COMPILATION_CACHE_DIR",
        "XLA_FLAGS",
    }


def test_a_flag_the_user_set_is_not_repeated():
    environ = {
        "XLA_FLAGS": "--xla_gpu_triton_gemm_any=false"
        " --xla_cpu_enable_concurrency_optimized_scheduler=true",
        "JAX_DEFAULT_MATMUL_PRECISION": "default",
        "JAX_COMPILATION_CACHE_DIR": "",  # the user turned the cache off
    }
    runtime.apply_defaults(environ)
    assert environ["JAX_COMPILATION_CACHE_DIR"] == ""
    assert environ["XLA_FLAGS"] == (
        "--xla_gpu_triton_gemm_any=false --xla_cpu_enable_concurrency_optimized_scheduler=true"
    )
    assert environ["JAX_DEFAULT_MATMUL_PRECISION"] == "default"
    assert environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"
    assert runtime.apply_defaults(environ) == {}  # a second call changes nothing


def _run_python(code: str, environ=os.environ) -> subprocess.CompletedProcess:
    """Runs `code` in a fresh interpreter on the CPU, in the repository root."""
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**environ, "JAX_PLATFORMS": "cpu"},
    )  # fmt: skip


def test_batched_physics_loop_finishes_on_the_cpu():
    """Without --xla_cpu_enable_concurrency_optimized_scheduler=false (which `import envs`
    adds) this waits forever (jax 0.10.2, 2 cores): the timeout fails the test."""
    environ = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    result = _run_python(LOOPED_PHYSICS_AT_2048_ENVS, environ)
    assert result.returncode == 0, result.stderr[-2000:]


def test_importing_the_project_prints_nothing_about_warp():
    """mujoco-mjx prints "Failed to import warp" on import when warp-lang is absent (we use its
    JAX back end); our modules catch it, brax's importers included, and log it at DEBUG."""
    bare = _run_python("import mujoco.mjx")
    assert bare.returncode == 0, bare.stderr[-2000:]
    if "Failed to import warp" not in bare.stdout:
        pytest.skip("warp-lang is installed here: mujoco.mjx prints nothing to catch")
    ours = _run_python(
        "import logging; logging.basicConfig(level=logging.DEBUG)\n"
        "import adasac_jax.probe_envs, envs, adasac_jax.trainer"
    )
    assert ours.returncode == 0, ours.stderr[-2000:]
    assert ours.stdout == "", ours.stdout
    assert "mujoco.mjx printed on import: Failed to import warp" in ours.stderr


def test_the_env_package_stands_alone():
    """envs imports nothing of adasac_jax (its start-up settings are envs/startup.py)."""
    code = "import sys, envs; print([m for m in sys.modules if m.startswith('adasac_jax')])"
    result = _run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
