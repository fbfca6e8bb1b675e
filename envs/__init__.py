"""Named MJX navigation scenes (Playground style): `make(name)`, `default_config(name)`."""

from __future__ import annotations

from envs import startup

startup.avoid_cpu_hang()  # before JAX's CPU backend starts: batched MJX loops hang without it
startup.import_mjx_quietly()  # without its "Failed to import warp" lines

from envs.config import (  # noqa: E402
    SIM2REAL,
    SIM2REAL_FIELDS,
    RewardConfig,
    RobotConfig,
    SceneConfig,
    parse_settings,
    with_settings,
)
from envs.nav_env import NavEnv, State  # noqa: E402
from envs.wrappers import AutoReset, batch_step  # noqa: E402

_SCENES = {
    "static": SceneConfig(name="static", num_pillars=6, num_movers=0),
    "dynamic": SceneConfig(name="dynamic", num_pillars=6, num_movers=3),
    "dense": SceneConfig(name="dense", num_pillars=12, num_movers=6),
    # An empty arena: the quickest scene to learn, used by fast tests and smoke runs.
    "empty": SceneConfig(name="empty", num_pillars=0, num_movers=0),
}


def scene_names() -> tuple[str, ...]:
    return tuple(_SCENES)


def default_config(name: str = "dynamic") -> SceneConfig:
    """The configuration of a registered scene; raises ValueError for an unknown name."""
    if name not in _SCENES:
        raise ValueError(f"unknown scene {name!r}; choose one of {', '.join(_SCENES)}")
    return _SCENES[name]


def make(
    name: str = "dynamic", config: SceneConfig | None = None, batch_size: int | None = None,
    **overrides,
) -> NavEnv:  # fmt: skip
    """Builds the env of scene `name` (or of `config`), with field `overrides` applied;
    `batch_size`: the envs stepped together (physics_impl="warp" needs it)."""
    cfg = config if config is not None else default_config(name)
    return NavEnv(cfg.replace(**overrides) if overrides else cfg, batch_size=batch_size)


__all__ = [
    "SIM2REAL",
    "SIM2REAL_FIELDS",
    "AutoReset",
    "NavEnv",
    "RewardConfig",
    "RobotConfig",
    "SceneConfig",
    "State",
    "batch_step",
    "default_config",
    "make",
    "parse_settings",
    "scene_names",
    "with_settings",
]
