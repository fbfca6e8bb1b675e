"""benchmarks/time_to_success.py checks its `--set` values before any trainer runs; Brax's
trainers get the scene our run sees."""

import argparse
import pathlib
import re
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "benchmarks"))
import time_to_success  # noqa: E402
from common import overrides, scene_overrides  # noqa: E402


def settings(algos, brax, pairs):
    return argparse.Namespace(
        algos=algos, brax=brax, scene="dynamic", preset="gpu",
        set=overrides(pairs),
    )  # fmt: skip


@pytest.mark.parametrize(
    ("algos", "brax", "pairs", "message"),
    [
        ([], ["ppo"], ["activation=gelu"], "ppo: unknown activation 'gelu'"),
        ([], ["sac"], ["num_envs=-3"], "sac: num_envs must be positive, got -3"),
        (["qlearning"], [], ["hidden=(0,64)"], "qlearning: hidden sizes must be positive"),
        (["improved_sac"], ["ppo"], ["grad_updates_per_step=4"], "ppo: --grad-updates-per-step"),
        (["sac"], ["sac"], ["actor_lr=1e-4"], "--set actor_lr: Brax's SAC has no counterpart"),
        ([], ["ppo"], ["normalize_obs=False"], "--set normalize_obs: Brax's PPO has no"),
    ],
)
def test_bad_settings_stop_before_any_run(algos, brax, pairs, message):
    """A value Brax's trainer would take without complaint (an unknown activation was a
    KeyError deep in the harness; a SAC-only field was ignored by Brax's PPO) stops the
    benchmark with train.py's one-line error, naming the run it is bad for; so does one the
    harness does not hand to Brax (Brax's SAC has one learning rate: ours's critic_lr)."""
    with pytest.raises(SystemExit, match=re.escape(message)):
        time_to_success.check_settings(settings(algos, brax, pairs))


def test_good_settings_pass():
    pairs = ["activation=swish", "num_envs=64", "lidar_frames=2"]
    args = settings(["improved_sac", "sac"], ["sac", "ppo"], pairs)
    time_to_success.check_settings(args)
    assert args.set == {"activation": "swish", "num_envs": 64, "lidar_frames": 2}


@pytest.mark.parametrize(
    ("algo", "pairs", "scene"),
    [("sac", [], {"lidar_frames": 2}), ("ppo", [], {"lidar_frames": 1}),
     ("sac", ["lidar_frames=1", "obstacle_contacts=True", "num_envs=64"],
      {"lidar_frames": 1, "obstacle_contacts": True})],
)  # fmt: skip
def test_brax_sees_the_presets_scene_fields_and_the_set_ones(algo, pairs, scene):
    """The env handed to Brax's trainer (brax_run, train_throughput's brax_sac) takes the
    gpu preset's scene fields, 0.12's two scans for the SAC family, and what --set changes."""
    from adasac_jax.algorithms import preset_values

    assert scene_overrides({**preset_values("gpu", algo), **overrides(pairs)}) == scene
