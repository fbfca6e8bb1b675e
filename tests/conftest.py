"""One persistent XLA compilation cache for the whole test session, in a fresh temporary folder.

Several tests start train.py or eval.py in a subprocess (a killed run and its resume, the
4-device checks, the command lines); each process would otherwise compile the same MJX
programs again. The folder is new for every session, so no result depends on an earlier run.
"""

import os
import shutil
import tempfile

import jax

_CACHE = tempfile.mkdtemp(prefix="adasac-xla-cache-")


def pytest_configure(config):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE  # inherited by the subprocesses
    jax.config.update("jax_compilation_cache_dir", _CACHE)


def pytest_unconfigure(config):
    shutil.rmtree(_CACHE, ignore_errors=True)
