"""What `import envs` does before MJX loads, importing nothing of JAX itself: the XLA flag
without which batched MJX loops hang on the CPU, and MJX's import without the lines it prints
when its optional Warp back end is missing. adasac_jax.runtime applies the same flag."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys

CPU_FLAG = ("xla_cpu_enable_concurrency_optimized_scheduler", "false")
"""On the CPU (jax 0.10.2), a loop over `mjx.step` of the default scene batched over 2048 or
more envs never finishes with XLA's concurrency-optimised scheduler: every thread waits, none
computes (tests/test_runtime.py runs it). No effect on a GPU."""


def add_xla_flag(environ, name: str, value: str) -> bool:
    """Appends --name=value to environ's XLA_FLAGS unless the flag is there; True if added."""
    flags = environ.get("XLA_FLAGS", "")
    if name in flags:
        return False
    environ["XLA_FLAGS"] = f"{flags} --{name}={value}".strip()
    return True


def avoid_cpu_hang(environ=os.environ) -> None:
    """Adds CPU_FLAG unless XLA_FLAGS sets it; takes effect if JAX's CPU backend has not yet
    started (scripts and notebooks that import envs first need nothing else)."""
    add_xla_flag(environ, *CPU_FLAG)


def import_mjx_quietly() -> None:
    """Imports mujoco.mjx with its standard output caught. Without the optional warp-lang
    package (physics_impl="jax" needs none) mujoco-mjx 3.17 prints "Failed to import warp"
    and "Failed to import mujoco_warp" on every import; that text goes to this module's logger
    at DEBUG level instead. Nothing else is changed, and an import error still raises."""
    if "mujoco.mjx" in sys.modules:
        return
    caught = io.StringIO()
    with contextlib.redirect_stdout(caught):
        import mujoco.mjx  # noqa: F401
    if caught.getvalue():
        logging.getLogger(__name__).debug("mujoco.mjx printed on import: %s", caught.getvalue())
