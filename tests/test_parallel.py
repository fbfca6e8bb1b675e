"""Data parallelism: the split checks on one device, and tests/multidevice_checks.py on 4
forced CPU devices in a separate process (XLA's device count is fixed when JAX starts)."""

import os
import pathlib
import subprocess
import sys

import pytest

from adasac_jax import parallel
from adasac_jax.algorithms import check_devices, preset_values
from adasac_jax.config import TrainArgs, resolve

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_one_device_is_the_identity():
    shards = parallel.Shards()
    assert shards.local(10, "num_envs") == 10
    assert shards.mean(3.0) == 3.0 and shards.sum(2) == 2
    assert int(shards.index()) == 0


@pytest.mark.parametrize(
    ("algo", "devices", "message"),
    [
        ("sac", 3, "num_envs=32 is not divisible by the 3 devices"),
        ("qlearning", 64, "num_envs=32 is not divisible by the 64 devices"),
        ("sac", 0, "devices must be positive, got 0"),
    ],
)
def test_uneven_split_names_the_numbers(algo, devices, message):
    with pytest.raises(ValueError, match=message):
        check_devices(algo, preset_values("cpu", algo), devices)


def test_batch_must_split_too():
    values = {**preset_values("cpu", "sac"), "num_envs": 8, "batch_size": 100}
    with pytest.raises(ValueError, match="batch_size=100 is not divisible by the 8 devices"):
        check_devices("sac", values, 8)


def test_more_devices_than_jax_sees_is_an_error():
    with pytest.raises(ValueError, match="devices=2 but JAX sees 1 cpu device"):
        resolve(TrainArgs(algo="sac", preset="smoke", devices=2))


def test_four_cpu_devices():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0",
         "tests/multidevice_checks.py"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-3000:]
    assert "passed" in result.stdout and "skipped" not in result.stdout, result.stdout[-2000:]
