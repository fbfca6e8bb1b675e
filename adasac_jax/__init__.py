"""adasac_jax: functional SAC, improved SAC, PPO and Q-learning on MJX navigation.

`adasac_jax.load_policy(run_dir)` and `adasac_jax.evaluate(policy, ...)` (adasac_jax/api.py)
are imported on first use, so that `import adasac_jax.runtime` can set JAX's options before
JAX starts.
"""

__version__ = "0.20.0"
"""The package version (pyproject.toml reads it from here), recorded in every run's final.json."""

__all__ = ["Policy", "__version__", "evaluate", "load_policy"]


def __getattr__(name: str):
    if name in __all__:
        from adasac_jax import api

        return getattr(api, name)
    raise AttributeError(f"module 'adasac_jax' has no attribute {name!r}")
