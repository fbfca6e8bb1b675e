"""JAX settings for training, applied by train.py before JAX starts, each only when the user
has not set it (an environment variable already set always wins). No effect on a CPU.

- JAX_DEFAULT_MATMUL_PRECISION=highest: float32 matmuls in full precision. On TF32 GPUs
  (Ampere and later) the default rounds matmul inputs to 10 mantissa bits, which changes
  SAC's targets and at times its stability (MuJoCo Playground issue 86).
- XLA_PYTHON_CLIENT_PREALLOCATE=false: take GPU memory as needed instead of 75% up front,
  so runs can share a GPU and the peak memory we report is the run's own.
- XLA_FLAGS += --xla_gpu_triton_gemm_any=True: Triton kernels for every matmul (MuJoCo
  Playground's setting; faster for small networks).
"""

from __future__ import annotations

import os

DEFAULTS = {
    "JAX_DEFAULT_MATMUL_PRECISION": "highest",
    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
}
XLA_FLAG = "--xla_gpu_triton_gemm_any=True"


def apply_defaults(environ=os.environ) -> dict[str, str]:
    """Sets the defaults that are unset; returns what it set. Call before importing jax."""
    applied = {}
    for name, value in DEFAULTS.items():
        if name not in environ:
            environ[name] = applied[name] = value
    flags = environ.get("XLA_FLAGS", "")
    if "xla_gpu_triton_gemm_any" not in flags:
        environ["XLA_FLAGS"] = applied["XLA_FLAGS"] = f"{flags} {XLA_FLAG}".strip()
    return applied
