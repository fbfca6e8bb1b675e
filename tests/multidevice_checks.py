"""Data parallelism on 4 CPU devices. tests/test_parallel.py runs this file in its own pytest
process with XLA_FLAGS=--xla_force_host_platform_device_count=4 (the flag must be set before
JAX starts, and the rest of the suite runs on one device).

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m pytest tests/multidevice_checks.py
"""

import json

import jax
import numpy as np
import pytest

import envs
from adasac_jax import parallel
from adasac_jax.algorithms import make_algorithm
from adasac_jax.config import TrainArgs, scene_config
from adasac_jax.dqn import DQNConfig, make_dqn
from adasac_jax.ppo import PPOConfig, make_ppo
from adasac_jax.probe_envs import DiscreteChain, Reach1D
from adasac_jax.run_dir import load_policy_params, read_config
from adasac_jax.sac import SACConfig, make_sac
from adasac_jax.trainer import train

if jax.device_count() < 4:
    pytest.skip("needs 4 devices: run through tests/test_parallel.py", allow_module_level=True)

DEVICES = 4
OFFPOLICY = dict(num_envs=8, batch_size=32, buffer_size=800, hidden=(32, 32),
                 grad_updates_per_step=2, steps_per_iteration=5, learning_starts=64)  # fmt: skip
CASES = {
    # improved SAC's adaptive learning rate reads the loss, so it also checks the reductions
    "improved_sac": (make_sac, SACConfig(**OFFPOLICY, adaptive_lr=True), Reach1D),
    "qlearning": (make_dqn, DQNConfig(**OFFPOLICY, eps_decay_steps=200), DiscreteChain),
    # one minibatch: each device's shuffle then only reorders a mean (see make_ppo)
    "ppo": (
        make_ppo,
        PPOConfig(
            num_envs=8, steps_per_iteration=8, num_minibatches=1, update_epochs=2, hidden=(32, 32)
        ),
        Reach1D,
    ),  # fmt: skip
}
ITERATIONS = 6


def train_on(name: str, devices: int, config=None):
    make, default, env_cls = CASES[name]
    algo = make(config or default, envs.AutoReset(env_cls()), parallel.Shards(count=devices))
    functions = (algo.init, algo.prefill, algo.train_iteration)
    if devices > 1:
        functions = parallel.data_parallel(algo, parallel.make_mesh(devices))
    init, prefill, iterate = (jax.jit(f) for f in functions)
    state = prefill(init(jax.random.PRNGKey(3)))
    history = []
    for _ in range(ITERATIONS):
        state, metrics = iterate(state)
        history.append(jax.device_get(metrics))
    return state, history


@pytest.fixture(scope="module", params=list(CASES))
def runs(request):
    return request.param, train_on(request.param, 1), train_on(request.param, DEVICES)


def test_four_devices_train_like_one(runs):
    """Same global batch, same per-row random numbers: the same training, up to the order of
    floating-point sums (the all-reduce sums per device first)."""
    name, (one, one_log), (four, four_log) = runs
    assert jax.device_get(one.counters) == jax.device_get(four.counters)
    for a, b in zip(one_log, four_log, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_allclose(b[key], a[key], rtol=2e-4, atol=2e-5, err_msg=key)
    leaves_one = jax.tree_util.tree_leaves_with_path(jax.device_get(one))
    leaves_four = jax.tree.leaves(jax.device_get(four))
    assert len(leaves_one) == len(leaves_four)
    for (path, a), b in zip(leaves_one, leaves_four, strict=True):
        assert a.shape == b.shape, jax.tree_util.keystr(path)
        np.testing.assert_allclose(b, a, rtol=2e-4, atol=2e-5, err_msg=jax.tree_util.keystr(path))


def test_state_is_split_and_parameters_identical_on_every_device(runs):
    name, _, (four, _) = runs
    specs = parallel.state_specs(four)
    flat_specs = jax.tree.leaves(specs, is_leaf=lambda x: isinstance(x, jax.sharding.PartitionSpec))
    for leaf, spec in zip(jax.tree.leaves(four), flat_specs, strict=True):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        assert len(shards) == DEVICES
        if spec == jax.sharding.PartitionSpec():  # replicated: bitwise the same everywhere
            for other in shards[1:]:
                np.testing.assert_array_equal(other, shards[0])
        else:  # split: each device holds a quarter of the envs
            axis = list(spec).index(parallel.AXIS)
            assert shards[0].shape[axis] * DEVICES == leaf.shape[axis]
    assert four.env_state.obs.sharding.spec == jax.sharding.PartitionSpec(parallel.AXIS)


def test_ppo_minibatches_stay_replicated():
    """Several minibatches: the devices' runs differ from one device's, but never drift apart."""
    config = PPOConfig(num_envs=8, steps_per_iteration=8, num_minibatches=4, update_epochs=2,
                       hidden=(32, 32))  # fmt: skip
    state, history = train_on("ppo", DEVICES, config)
    for leaf in jax.tree.leaves(state.policy_params):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        for other in shards[1:]:
            np.testing.assert_array_equal(other, shards[0])
    assert all(np.isfinite(m["loss/total"]) for m in history)


@pytest.mark.parametrize(
    ("make", "config", "message"),
    [
        (make_sac, SACConfig(**{**OFFPOLICY, "num_envs": 6}),
         "num_envs=6 is not divisible by the 4 devices"),
        (make_sac, SACConfig(**{**OFFPOLICY, "batch_size": 30}),
         "batch_size=30 is not divisible by the 4 devices"),
        (make_dqn, DQNConfig(**{**OFFPOLICY, "num_envs": 10}),
         "num_envs=10 is not divisible by the 4 devices"),
        (make_ppo, PPOConfig(num_envs=8, steps_per_iteration=3, num_minibatches=4),
         "num_envs \\* steps_per_iteration / 4 devices = 6 is not divisible by num_minibatches=4"),
    ],
)  # fmt: skip
def test_uneven_splits_are_errors(make, config, message):
    with pytest.raises(ValueError, match=message):
        make(config, envs.AutoReset(Reach1D()), parallel.Shards(count=DEVICES))


def test_mjx_training_on_four_devices_resumes_exactly(tmp_path):
    """train.py's path on the MJX env: all 4 devices by default, checkpoints of the global
    arrays, a resume equal to the uninterrupted run, one policy file; plain SAC (the suite's
    one MJX run of it) keeps its learning rate and reward weights fixed."""
    common = dict(algo="sac", scene="empty", preset="smoke", eval_episodes=8, progress=False,
                  out=str(tmp_path), checkpoint_every=2)  # fmt: skip
    train(TrainArgs(total_env_steps=480, name="whole", **common))  # 160 prefill + 4 x 80
    train(TrainArgs(total_env_steps=320, name="split", **common))
    train(TrainArgs(resume=str(tmp_path / "split"), total_env_steps=480, progress=False))
    whole, split = (tmp_path / "whole", tmp_path / "split")
    assert json.loads((whole / "config.json").read_text())["devices"] == DEVICES
    rows = [
        [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        for run in (whole, split)
    ]
    assert all(r["lr_multiplier"] == 1.0 for r in rows[0])  # plain SAC: fixed learning rate
    assert all(r["weight/w1"] == pytest.approx(0.5) for r in rows[0])  # and fixed weighting
    drop = ("wall_time", "env_steps_per_s")
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows[0]] == [
        {k: v for k, v in r.items() if k not in drop} for r in rows[1]
    ]
    assert (whole / "policy.msgpack").read_bytes() == (split / "policy.msgpack").read_bytes()
    # eval.py's path: a one-device algorithm reads the 4-device checkpoint and final policy
    cfg = read_config(whole)
    one_device = make_algorithm(cfg["algo"], cfg, envs.AutoReset(envs.NavEnv(scene_config(cfg))))
    final = load_policy_params(whole, cfg, one_device, checkpoint=None)
    last = load_policy_params(whole, cfg, one_device, checkpoint=4)
    for a, b in zip(jax.tree.leaves(final), jax.tree.leaves(last), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="trained on 4 device\\(s\\); resume it with --devices 4"):
        train(TrainArgs(resume=str(split), total_env_steps=640, devices=2, progress=False))
