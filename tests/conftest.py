"""The test session runs under train.py's JAX settings, with one persistent XLA compilation
cache in a fresh temporary folder.

Several tests start train.py or eval.py in a subprocess (a killed run and its resume, the
4-device checks, the command lines), and pytest-xdist runs the test files in two worker
processes (pyproject.toml's `-n 2 --dist loadfile`); each process would otherwise compile the
same MJX programs again. The cache key holds the XLA flags and JAX's settings, so the session
applies the defaults the command lines apply (`runtime.apply_defaults`, before JAX starts): a
subprocess or the other worker then loads what a test compiled. The first process of the
session makes the folder and removes it at the end; the workers and subprocesses it starts
inherit it (ADASAC_TEST_XLA_CACHE). The folder is new for every session, so no result
depends on an earlier run.
"""

import os
import shutil
import tempfile

from adasac_jax import runtime

_SHARED = "ADASAC_TEST_XLA_CACHE"
_OWNER = not os.environ.get(_SHARED)
_CACHE = os.environ.get(_SHARED) or tempfile.mkdtemp(prefix="adasac-xla-cache-")
os.environ[_SHARED] = _CACHE
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # inherited by the subprocesses
runtime.apply_defaults()  # what train.py and eval.py set, before JAX starts

import jax  # noqa: E402


def pytest_configure(config):
    jax.config.update("jax_compilation_cache_dir", _CACHE)  # should a plugin have started JAX


def pytest_unconfigure(config):
    if _OWNER:
        shutil.rmtree(_CACHE, ignore_errors=True)


def run_script(name: str, argv, monkeypatch) -> int:
    """`python {name}.py ARGV`'s main() in this process, sharing the programs compiled here.
    The session applied the command lines' JAX settings already (above), so the script's
    own apply_defaults is a no-op; `monkeypatch` puts sys.argv back afterwards."""
    import importlib.util
    import pathlib
    import sys

    monkeypatch.setattr(runtime, "apply_defaults", lambda *a, **k: {})
    path = pathlib.Path(__file__).resolve().parents[1] / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    monkeypatch.setattr(sys, "argv", [f"{name}.py", *map(str, argv)])
    return module.main()
