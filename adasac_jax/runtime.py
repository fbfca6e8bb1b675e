"""JAX settings, each set only when the user has not set it (an environment variable or XLA
flag already set always wins), by `apply_defaults`, which train.py calls before JAX starts.
`import envs` adds the CPU scheduler flag alone (envs/startup.py), for notebooks that never
call apply_defaults.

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
- XLA_FLAGS += --xla_cpu_enable_concurrency_optimized_scheduler=false (envs.startup.CPU_FLAG):
  batched MJX loops hang on the CPU without it. No effect on a GPU.
"""

from __future__ import annotations

import os

DEFAULTS = {
    "JAX_DEFAULT_MATMUL_PRECISION": "highest",
    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
}
GPU_FLAG = ("xla_gpu_triton_gemm_any", "True")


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
    from envs import startup  # imports JAX: after the variables above, which JAX reads

    for flag in (GPU_FLAG, startup.CPU_FLAG):
        if startup.add_xla_flag(environ, *flag):
            applied["XLA_FLAGS"] = environ["XLA_FLAGS"]
    return applied
