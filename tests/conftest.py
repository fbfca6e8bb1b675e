"""The test session runs under train.py's JAX settings with JAX's persistent compilation
cache off, for every worker and subprocess: with the cache shared by the two pytest-xdist
workers, jaxlib 0.10.2 on the CPU at times died of a segmentation fault while writing an
executable to it (compilation_cache.put_executable_and_time) or compiling beside it, which
failed whole test files. The one test about the cache (a killed run's resume loads its
compiled iteration) gives its two subprocesses a cache folder of their own.
"""

import os

from adasac_jax import runtime

os.environ["JAX_COMPILATION_CACHE_DIR"] = ""  # off; inherited by the subprocesses
runtime.apply_defaults()  # what train.py and eval.py set, before JAX starts

import jax  # noqa: E402


def pytest_configure(config):
    jax.config.update("jax_compilation_cache_dir", None)  # should a plugin have started JAX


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
