"""JAX settings, each set only when the user has not set it (an environment variable or XLA
flag already set always wins): all of them by `apply_defaults`, which train.py calls before
JAX starts; the CPU scheduler flag alone by `avoid_cpu_hang`, which `import envs` calls.

- JAX_DEFAULT_MATMUL_PRECISION=highest: float32 matmuls in full precision. On TF32 GPUs
  (Ampere and later) the default rounds matmul inputs to 10 mantissa bits, which changes
  SAC's targets and at times its stability (MuJoCo Playground issue 86).
- XLA_PYTHON_CLIENT_PREALLOCATE=false: take GPU memory as needed instead of 75% up front,
  so runs can share a GPU and the peak memory we report is the run's own.
- XLA_FLAGS += --xla_gpu_triton_gemm_any=True: Triton kernels for every matmul (MuJoCo
  Playground's setting; faster for small networks). No effect on a CPU.
- JAX_COMPILATION_CACHE_DIR=$XDG_CACHE_HOME/adasac_jax/jax (~/.cache when XDG_CACHE_HOME is
  unset): JAX's persistent compilation cache, so a second run of the same program (a resume,
  another seed, eval.py) loads what the first compiled instead of compiling it again
  (docs/lab/benchmarks.md measures it). Set it to an empty string to turn the cache off.
- XLA_FLAGS += --xla_cpu_enable_concurrency_optimized_scheduler=false: on the CPU (jax
  0.10.2), a loop over `mjx.step` of the default scene batched over 2048 or more envs never
  finishes with XLA's concurrency-optimised scheduler: every thread waits, none computes
  (tests/test_runtime.py runs it). No effect on a GPU.

`import_mjx_quietly`, which `import envs` also calls, is not a setting: it keeps MJX's import
from printing that its optional Warp back end is missing.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys

DEFAULTS = {
    "JAX_DEFAULT_MATMUL_PRECISION": "highest",
    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
}
GPU_FLAG = ("xla_gpu_triton_gemm_any", "True")
CPU_FLAG = ("xla_cpu_enable_concurrency_optimized_scheduler", "false")


def apply_defaults(environ=os.environ) -> dict[str, str]:
    """Sets the defaults that are unset; returns what it set. Call before importing jax."""
    applied = {}
    cache_home = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    defaults = {
        **DEFAULTS,
        "JAX_COMPILATION_CACHE_DIR": os.path.join(cache_home, "adasac_jax", "jax"),
    }
    for name, value in defaults.items():
        if name not in environ:
            environ[name] = applied[name] = value
    for flag in (GPU_FLAG, CPU_FLAG):
        if _add_xla_flag(environ, *flag):
            applied["XLA_FLAGS"] = environ["XLA_FLAGS"]
    return applied


def avoid_cpu_hang(environ=os.environ) -> None:
    """Only the CPU scheduler flag; `import envs` calls it, so that scripts and notebooks that
    never call apply_defaults do not hang either. Takes effect if JAX has not yet started."""
    _add_xla_flag(environ, *CPU_FLAG)


def import_mjx_quietly() -> None:
    """Imports mujoco.mjx with its standard output caught. Without the optional warp-lang
    package (we use MJX's JAX back end) mujoco-mjx 3.17 prints "Failed to import warp" and
    "Failed to import mujoco_warp" on every import; that text goes to this module's logger
    at DEBUG level instead. Nothing else is changed, and an import error still raises."""
    if "mujoco.mjx" in sys.modules:
        return
    caught = io.StringIO()
    with contextlib.redirect_stdout(caught):
        import mujoco.mjx  # noqa: F401
    if caught.getvalue():
        logging.getLogger(__name__).debug("mujoco.mjx printed on import: %s", caught.getvalue())


def _add_xla_flag(environ, name: str, value: str) -> bool:
    flags = environ.get("XLA_FLAGS", "")
    if name in flags:
        return False
    environ["XLA_FLAGS"] = f"{flags} --{name}={value}".strip()
    return True
