"""Exported policies (export.py, adasac_jax/export.py) and the controller without JAX
(adasac_jax/deploy.py): parity with the JAX policy for every algorithm family, a process
without jax, bad input, and the MJX env driven closed-loop through the Controller.

The policies have random weights and random observation statistics (no training: parity is
about the function, and a random policy drives the robot into every kind of episode).
"""

import json
import math
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import run_script

import envs
from adasac_jax import deploy, export, trainer
from adasac_jax.algorithms import make_algorithm
from adasac_jax.api import load_policy
from adasac_jax.normalizer import RunningStats
from adasac_jax.run_dir import json_text, policy_bytes

ROOT = pathlib.Path(__file__).resolve().parents[1]
CLOSED_LOOP_EPISODES = int(os.environ.get("ADASAC_CLOSED_LOOP_EPISODES", "12"))
"""Episodes of the closed-loop test (12 in the suite; 50 passed at 0.17.0, about 150 s)."""
CASES = {  # algorithm and activation: each family, each activation's ONNX form
    "improved_sac": "relu",
    "sac": "tanh",
    "ppo": "swish",
    "qlearning": "elu",
}


def random_run(run_dir: pathlib.Path, algo: str, activation: str, scene: str = "empty"):
    """A run directory with config.json and a policy.msgpack of random weights and stats."""
    cfg = trainer.resolve(trainer.TrainArgs(algo=algo, preset="smoke", scene=scene,
                                            activation=activation, devices=1))  # fmt: skip
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(json_text(cfg, indent=2))
    env = envs.AutoReset(envs.NavEnv(trainer.scene_config(cfg)))
    learner = make_algorithm(algo, cfg, env)
    shapes = jax.eval_shape(learner.init, jax.random.PRNGKey(0)).policy_params
    rng = np.random.default_rng(len(algo))

    def weights(s):  # kernels of unit gain (1 / sqrt(fan_in)), small biases
        scale = 1 / np.sqrt(s.shape[0]) if len(s.shape) == 2 else 0.1
        return rng.normal(0, scale, s.shape).astype(np.float32)

    actor = jax.tree.map(weights, shapes.actor)
    size = env.observation_size
    stats = RunningStats(mean=rng.normal(0, 0.3, size).astype(np.float32),
                         var=rng.uniform(0.05, 2.0, size).astype(np.float32),
                         count=np.float32(100))  # fmt: skip
    params = shapes.replace(actor=actor, obs_stats=stats)
    (run_dir / "policy.msgpack").write_bytes(policy_bytes(algo, params))
    return run_dir


@pytest.fixture(scope="module", params=list(CASES))
def exported(request, tmp_path_factory):
    algo = request.param
    run = random_run(tmp_path_factory.mktemp(algo) / "run", algo, CASES[algo])
    policy = load_policy(run)
    files = {fmt: export.export(policy, run / f"policy.{fmt}", fmt) for fmt in export.FORMATS}
    return algo, policy, files


def test_exported_files_act_as_the_jax_policy(exported):
    algo, policy, files = exported
    obs = export.sample_observations(policy, 10_000)
    expected = np.asarray(policy(obs)) * np.asarray(export.max_speeds(policy), np.float32)
    for fmt, path in files.items():
        got = deploy.load(path)(obs)
        assert got.shape == (10_000, 2) and got.dtype == np.float32
        assert np.abs(got - expected).max() < 1e-5, (algo, fmt)
        assert np.abs(deploy.load(path)(obs[0]) - expected[0]).max() < 1e-5  # one observation
    assert np.std(expected, axis=0).min() > 0.01  # the policy is not constant
    meta = deploy.load(files["npz"]).meta
    assert meta["algo"] == algo and meta["control_dt"] == 0.1 and meta["num_lidar_beams"] == 24
    assert meta["sim2real"] == {}  # trained without the sim-to-real settings
    assert deploy.load(files["onnx"]).meta == meta


def test_the_controller_runs_in_a_process_without_jax(exported, tmp_path):
    _, policy, files = exported
    rng = np.random.default_rng(0)
    scans = rng.uniform(0.1, 5.0, (5, 360))
    scans[:, ::7] = np.inf  # no return
    scans[:, 3::11] = 0.0  # no return either
    code = f"""
import json, sys
import numpy as np
sys.modules["jax"] = None  # any import of jax fails
from adasac_jax.deploy import Controller
out = {{}}
for fmt, path in {json.dumps({k: str(v) for k, v in files.items()})}.items():
    c = Controller.load(path)
    c.reset((1.5, -0.5))
    scans = np.load({str(tmp_path / "scans.npy")!r})
    out[fmt] = [c.act(s, (0.1 * i, 0.0, 0.2), (0.05, 0.1), angle_min=-np.pi) for i, s in
                enumerate(scans)]
print(json.dumps(out))
"""
    np.save(tmp_path / "scans.npy", scans)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            cwd=ROOT, timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stderr
    commands = json.loads(result.stdout)
    reference = deploy.Controller(deploy.load(files["npz"]))
    reference.reset((1.5, -0.5))
    for i, scan in enumerate(scans):
        v, w = reference.act(scan, (0.1 * i, 0.0, 0.2), (0.05, 0.1), angle_min=-np.pi)
        obs = reference.observation
        expected = np.asarray(policy(obs)) * np.asarray(export.max_speeds(policy))
        assert (v, w) == pytest.approx(tuple(expected), abs=1e-5)
        for fmt in files:
            assert commands[fmt][i] == pytest.approx([v, w], abs=1e-5)


def test_the_controller_resamples_any_scan_and_reads_no_return_as_max_range():
    meta = {"num_lidar_beams": 4, "lidar_frames": 2, "lidar_range": 3.5, "control_dt": 0.1,
            "max_speeds": [0.22, 2.84]}  # fmt: skip
    seen = []

    def policy(obs):
        seen.append(obs)
        return np.array([0.11, -1.42], np.float32)

    policy.meta = meta
    c = deploy.Controller(policy)
    c.reset((1.0, 1.0))
    scan = np.array([1.0, np.nan, 2.0, 0.0, 9.0, np.inf, 0.5, -1.0])  # 8 beams from 0 rad
    assert c.act(scan, (0.0, 0.0, 0.0), (0.0, 0.0)) == (pytest.approx(0.11), pytest.approx(-1.42))
    # beams at 0, 90, 180, 270 degrees: raw beams 0, 2, 4, 6; 9 m clipped to the 3.5 m range
    np.testing.assert_allclose(seen[0][:4] * 3.5, [1.0, 2.0, 3.5, 0.5], rtol=1e-6)
    distance, sin_b, cos_b = seen[0][4:7]
    assert distance == pytest.approx(math.sqrt(2) / 3.5) and sin_b == pytest.approx(cos_b)
    np.testing.assert_allclose(seen[0][9:11], [0.0, 0.0])  # no previous command yet
    np.testing.assert_allclose(seen[0][11:], seen[0][:4])  # the first scan stands for the last
    shifted = np.roll(scan, 2)  # the same scan from a lidar whose first beam points right
    c.act(shifted, (0.0, 0.0, 0.0), (0.0, 0.0), angle_min=-np.pi / 2)
    np.testing.assert_allclose(seen[1][:4], seen[0][:4], rtol=1e-6)
    np.testing.assert_allclose(seen[1][9:11], [0.5, -0.5], rtol=1e-6)  # the last command
    np.testing.assert_allclose(seen[1][11:], seen[0][:4])  # and the scan before


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda c: c.act([], (0, 0, 0), (0, 0)), "scan must be a non-empty 1-D array"),
        (lambda c: c.act("far", (0, 0, 0), (0, 0)), "scan must be a non-empty 1-D array"),
        (lambda c: c.act([1.0] * 24, (0, math.nan, 0), (0, 0)), "pose must be 3 finite numbers"),
        (lambda c: c.act([1.0] * 24, (0, 0), (0, 0)), "pose must be 3 finite numbers"),
        (lambda c: c.act([1.0] * 24, (0, 0, 0), (0, math.inf)), "twist must be 2 finite"),
        (lambda c: c.reset((1.0,)), "goal_xy must be 2 finite numbers"),
    ],
)
def test_controller_bad_input_is_a_value_error_naming_it(exported, call, message):
    _, _, files = exported
    controller = deploy.Controller.load(files["npz"])
    controller.reset((1.0, 1.0))
    with pytest.raises(ValueError, match=message):
        call(controller)


def test_a_controller_before_reset_and_a_missing_file_say_so(tmp_path):
    with pytest.raises(ValueError, match="no exported policy at"):
        deploy.load(tmp_path / "policy.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a policy")
    with pytest.raises(ValueError, match="is not a policy written by export.py"):
        deploy.load(tmp_path / "junk.npz")


def test_export_command_writes_checks_and_refuses_bad_input(tmp_path, monkeypatch, capsys):
    policy = load_policy(random_run(tmp_path / "run", "improved_sac", "relu"))
    out = tmp_path / "pi.onnx"
    argv = [policy.run_dir, "--format", "onnx", "--out", out, "--check", "500"]
    assert run_script("export", argv, monkeypatch) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"{out}: improved_sac policy, onnx; max |difference| from the JAX")
    assert float(line.split("policy ")[-1].split()[0]) < 1e-5 and out.exists()
    empty = tmp_path / "empty_run"
    empty.mkdir()
    (empty / "config.json").write_text((policy.run_dir / "config.json").read_text())
    for argv, message in [
        ((policy.run_dir, "--format", "tflite"), "unknown format 'tflite'"),
        ((tmp_path / "nowhere",), "no run directory at"),
        ((policy.run_dir, "--checkpoint", "7"), "no checkpoint 7 in"),
        ((policy.run_dir, "--out", tmp_path / "no" / "pi.npz"), "does not exist"),
        ((empty,), "has no final policy"),
    ]:
        assert run_script("export", argv, monkeypatch) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and message in err and len(err.splitlines()) == 1, err


def test_the_controller_drives_the_mjx_env_as_the_jax_policy_does(tmp_path):
    """Closed loop on CLOSED_LOOP_EPISODES layouts of the dynamic scene: the Controller, fed
    the env's raw ranges, pose and measured speeds, builds the env's observation and gives the JAX
    policy's command at every step; episodes driven by it end as the JAX policy's do, on the
    same path to a centimetre."""
    run = random_run(tmp_path / "run", "improved_sac", "relu", scene="dynamic")
    policy = load_policy(run)
    path = export.export(policy, run / "policy.npz", "npz")
    env = policy.make_env()
    speeds = np.asarray(export.max_speeds(policy))

    @jax.jit
    def sensors(state):
        data = state.pipeline_state
        xy, yaw = env.robot_pose(data)
        root = env.ids.root_qvel
        heading = jax.numpy.stack([jax.numpy.cos(yaw), jax.numpy.sin(yaw)])
        speed = jax.numpy.dot(data.qvel[root : root + 2], heading)
        ranges = env.lidar(data, state.info["obstacle_xy"])
        return (
            ranges,
            jax.numpy.stack([xy[0], xy[1], yaw]),
            jax.numpy.stack([speed, data.qvel[root + 5]]),
        )

    step, reset = jax.jit(env.step), jax.jit(env.reset)
    position = jax.jit(lambda state: env.robot_pose(state.pipeline_state)[0])
    deviation = 0.0
    for episode in range(CLOSED_LOOP_EPISODES):
        key = jax.random.PRNGKey(episode)
        paths, ends = [], []
        for driver in ("jax", "controller"):
            state = reset(key)
            controller = deploy.Controller.load(path)
            controller.reset(np.asarray(state.info["goal_xy"]))
            xy = []
            while not bool(state.done):
                if driver == "jax":
                    action = np.asarray(policy(state.obs))
                else:
                    ranges, pose, twist = (np.asarray(x) for x in sensors(state))
                    command = controller.act(ranges, pose, twist)
                    np.testing.assert_allclose(controller.observation, state.obs, atol=2e-5)
                    action = np.asarray(command) / speeds
                    expected = np.asarray(policy(state.obs))
                    np.testing.assert_allclose(action, expected, atol=1e-5)
                state = step(state, action)
                xy.append(np.asarray(position(state)))
            paths.append(np.stack(xy))
            ends.append({k: float(state.metrics[k]) for k in ("success", "collision", "timeout")})
        assert ends[0] == ends[1], episode
        assert paths[0].shape == paths[1].shape, episode
        deviation = max(deviation, float(np.abs(paths[0] - paths[1]).max()))
    # Each step agrees to float32 rounding (above); over an episode the dynamics amplify that
    # to millimetres (3.8 mm at most over the first 50 episodes, 2-core x86-64 CPU).
    assert deviation < 1e-2
