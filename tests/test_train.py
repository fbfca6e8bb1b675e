"""train.py end to end on the MJX env: improved SAC, PPO and Q-learning; resume, kill,
divergence, bad input.

Each distinct config compiles the whole MJX training loop once (about a minute on two CPU
cores); runs of the same config in this process share the compiled program, so the SAC-family
tests all run improved SAC (plain SAC's MJX run is tests/multidevice_checks.py's).
"""

import errno
import json
import logging
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import run_script

import envs
from adasac_jax.config import TrainArgs, given_flags, resolve, scene_config
from adasac_jax.loop import TrainingDiverged
from adasac_jax.programs import compile_ahead
from adasac_jax.run_dir import json_text, read_config
from adasac_jax.trainer import train, train_runs

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = dict(scene="empty", preset="smoke", eval_episodes=8, progress=False)


def strict_load_text(text):
    def refuse(constant):
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def strict_load(path):
    return strict_load_text(path.read_text())


def rows(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


def test_compile_ahead_keeps_one_executable_per_signature():
    import jax
    import jax.numpy as jnp

    double = jax.jit(lambda x: 2 * x)
    x = jnp.ones(3, jnp.float32)
    first = compile_ahead(double, x)
    assert compile_ahead(double, jnp.zeros(3, jnp.float32)) is first  # same signature
    assert compile_ahead(double, jnp.ones(4, jnp.float32)) is not first  # another shape
    assert compile_ahead(double, jnp.asarray(1.0)) is not compile_ahead(double, jnp.float32(1))
    np.testing.assert_array_equal(first.result()(x), [2.0, 2.0, 2.0])


def test_compile_ahead_forgets_a_failed_compile():
    """A compile that raised (out of memory, say) is compiled again on the next call."""
    import jax.numpy as jnp

    class FailsOnce:
        calls = 0

        def lower(self, *args):
            return self

        def compile(self):
            self.calls += 1
            if self.calls == 1:
                raise RuntimeError("RESOURCE_EXHAUSTED while compiling")
            return "executable"

    flaky, x = FailsOnce(), jnp.ones(2)
    failed = compile_ahead(flaky, x)
    with pytest.raises(RuntimeError, match="RESOURCE_EXHAUSTED"):
        failed.result()
    deadline = time.monotonic() + 10  # the done callback runs on the compile thread
    while compile_ahead(flaky, x) is failed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert compile_ahead(flaky, x).result() == "executable" and flaky.calls == 2


def test_old_runs_keep_their_scene(tmp_path):
    """A run saved before a scene field existed resumes and evaluates in the scene it trained
    in: with the obstacle contacts (off by default from 0.4) and one lidar scan (0.5)."""
    from adasac_jax.config import resolve, scene_config
    from adasac_jax.run_dir import read_config

    cfg = resolve(TrainArgs(algo="sac", **TINY))
    assert cfg["obstacle_contacts"] is False and not scene_config(cfg).obstacle_contacts
    on = resolve(TrainArgs(algo="sac", obstacle_contacts=True, **TINY))
    assert scene_config(on).obstacle_contacts
    newer = ("obstacle_contacts", "lidar_frames", "scene_overrides")
    old = {k: v for k, v in cfg.items() if k not in newer}
    (tmp_path / "config.json").write_text(json.dumps(old))
    restored = scene_config(read_config(tmp_path))
    assert restored.obstacle_contacts and restored.lidar_frames == 1
    stacked = resolve(TrainArgs(algo="sac", lidar_frames=2, **TINY))
    assert scene_config(stacked).lidar_frames == 2
    assert read_config(tmp_path)["scene_overrides"] == {}  # no sim-to-real settings
    adaptive = resolve(TrainArgs(algo="sac_ar", **TINY))
    (tmp_path / "config.json").write_text(
        json.dumps({k: v for k, v in adaptive.items() if k != "reward_weighting"})
    )
    assert read_config(tmp_path)["reward_weighting"] == "adaptive"  # the name's weighting


def test_sim2real_flags_set_the_scene_and_travel_through_config_json(tmp_path):
    from adasac_jax.config import resolve, scene_config
    from adasac_jax.run_dir import read_config

    cfg = resolve(TrainArgs(algo="ppo", sim2real=True, scene_set=("lidar_dropout=0.2",), **TINY))
    assert cfg["scene_overrides"] == {**envs.SIM2REAL, "lidar_dropout": 0.2}
    (tmp_path / "config.json").write_text(json_text(cfg))
    scene = scene_config(read_config(tmp_path))  # lists in JSON, tuples again here
    assert scene.sim2real_settings == cfg["scene_overrides"] and scene.friction_range == (0.6, 1.2)
    assert scene_config(cfg, "dense").lidar_dropout == 0.2  # robustness scenes keep them
    with pytest.raises(ValueError, match="unknown setting 'dropout=0.2'"):
        resolve(TrainArgs(algo="sac", scene_set=("dropout=0.2",), **TINY))
    with pytest.raises(ValueError, match="action_latency must be a whole number"):
        resolve(TrainArgs(algo="sac", scene_set=("action_latency=-1",), **TINY))


@pytest.mark.parametrize(
    ("algo", "preset", "flag", "frames"),
    [("improved_sac", "gpu", None, 2), ("sac", "gpu", None, 2), ("improved_sac", "gpu", 1, 1),
     ("ppo", "gpu", None, 1), ("qlearning", "gpu", None, 1), ("improved_sac", "cpu", None, 1),
     ("ppo", "cpu", 3, 3)],
)  # fmt: skip
def test_lidar_frames_come_from_the_preset_unless_set(algo, preset, flag, frames):
    """The SAC family's gpu preset appends the previous scan (0.12); every other preset keeps
    the paper's one; --lidar-frames overrides either, and a bad value names itself."""
    from adasac_jax.config import resolve, scene_config

    cfg = resolve(TrainArgs(algo=algo, preset=preset, lidar_frames=flag))
    assert cfg["lidar_frames"] == frames and scene_config(cfg).lidar_frames == frames
    with pytest.raises(ValueError, match="lidar_frames must be in \\[1, 8\\], got 0"):
        resolve(TrainArgs(algo=algo, preset=preset, lidar_frames=0))


def test_discrete_grid_is_a_qlearning_field_saved_with_the_run(tmp_path):
    """--discrete-linear / --discrete-angular set Q-learning's action set (the Q network's
    outputs follow it), are saved in config.json and read back as the scene's tuples; a run
    saved before 0.15 gets the 15 actions it trained with; other algorithms and values
    outside [-1, 1] are refused by name."""
    import jax

    import envs
    from adasac_jax.algorithms import make_algorithm
    from adasac_jax.config import resolve, scene_config
    from adasac_jax.run_dir import read_config

    linear, angular = (0.0, 0.25, 0.5, 0.75, 1.0), (-1.0, 0.0, 1.0)
    cfg = resolve(TrainArgs(algo="qlearning", discrete_linear=linear, discrete_angular=angular,
                            **TINY))  # fmt: skip
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    scene = scene_config(read_config(tmp_path))
    assert (scene.discrete_linear, scene.discrete_angular) == (linear, angular)
    env = envs.AutoReset(envs.NavEnv(scene))
    assert env.discrete_actions.shape == (15, 2)
    assert sorted(map(tuple, np.asarray(env.discrete_actions).tolist()))[:4] == [
        (0.0, -1.0), (0.0, 0.0), (0.0, 1.0), (0.25, -1.0)]  # fmt: skip
    params = jax.eval_shape(make_algorithm("qlearning", cfg, env).init, jax.random.PRNGKey(0))
    layers = params.q_params["params"]["MLP_0"]
    assert layers[max(layers)]["kernel"].shape[-1] == 15  # one Q value per action

    default = resolve(TrainArgs(algo="qlearning", **TINY))
    old = {k: v for k, v in default.items() if not k.startswith("discrete_")}
    (tmp_path / "config.json").write_text(json.dumps(old))
    restored = scene_config(read_config(tmp_path))
    assert restored.discrete_linear == (0.0, 0.5, 1.0)
    assert restored.discrete_angular == (-1.0, -0.5, 0.0, 0.5, 1.0)
    with pytest.raises(ValueError, match="--discrete-linear does not apply to algorithm 'sac'"):
        resolve(TrainArgs(algo="sac", discrete_linear=linear, **TINY))
    with pytest.raises(ValueError, match="discrete_angular must be a non-empty tuple"):
        resolve(TrainArgs(algo="qlearning", discrete_angular=(0.0, 1.5), **TINY))
    with pytest.raises(ValueError, match="discrete_linear must be a tuple of numbers, got 'abc'"):
        resolve(TrainArgs(algo="qlearning", discrete_linear="abc", **TINY))


@pytest.mark.parametrize(
    ("algo", "weighting", "adaptive_lr"),
    [("sac", "fixed", False), ("sac_ar", "adaptive", False), ("sac_alr", "fixed", True),
     ("improved_sac", "adaptive", True), ("ppo", "fixed", False), ("qlearning", "fixed", False)],
)  # fmt: skip
def test_each_algorithm_gets_its_reward_weighting_and_learning_rate(algo, weighting, adaptive_lr):
    """The ablations are the two switches apart: sac_ar the adaptive reward weights alone,
    sac_alr the loss-ratio learning rate alone (the MJX runs below train improved_sac and sac;
    the switches' own effects are tested in test_reward.py and test_sac_learning.py)."""
    from adasac_jax.algorithms import algorithm_config
    from adasac_jax.config import resolve, scene_config

    cfg = resolve(TrainArgs(algo=algo, **TINY))
    assert scene_config(cfg).reward.weighting == weighting
    assert getattr(algorithm_config(algo, cfg), "adaptive_lr", False) is adaptive_lr


def test_the_reward_weighting_is_a_setting_the_sac_names_decide():
    assert resolve(TrainArgs(algo="ppo", **TINY))["reward_weighting"] == "fixed"
    assert resolve(TrainArgs(algo="sac_ar", **TINY))["reward_weighting"] == "adaptive"
    cfg = resolve(TrainArgs(algo="qlearning", reward_weighting="adaptive", **TINY))
    assert scene_config(cfg).reward.weighting == "adaptive"
    with pytest.raises(ValueError, match="sac trains with the fixed reward weighting; --algo "
                                         "sac_ar is SAC with the adaptive one"):  # fmt: skip
        resolve(TrainArgs(algo="sac", reward_weighting="adaptive", **TINY))
    with pytest.raises(ValueError, match="--algo sac_alr is SAC with the fixed one"):
        resolve(TrainArgs(algo="improved_sac", reward_weighting="fixed", **TINY))
    with pytest.raises(ValueError, match="sets fixed weights; the adaptive weighting"):
        resolve(TrainArgs(algo="ppo", reward_weighting="adaptive", reward_weights=(1, 0, 0),
                          **TINY))  # fmt: skip


@pytest.mark.parametrize("algo", ["ppo", "qlearning"])
def test_ppo_and_qlearning_train_with_the_adaptive_reward(tmp_path, algo):
    """The weights move with goal proximity (empty scene: no obstacles) under either."""
    args = TrainArgs(algo=algo, reward_weighting="adaptive", total_env_steps=1200,
                     out=str(tmp_path), **TINY)  # fmt: skip
    summary = train(args)
    run = tmp_path / f"{algo}_empty_s0"
    assert read_config(run)["reward_weighting"] == "adaptive"
    log = rows(run)
    w1 = [r["weight/w1"] for r in log]
    assert len(log) >= 2 and all(np.isfinite(w1)) and max(w1) > min(w1)
    assert (
        all(np.isfinite(r["env_steps"]) for r in log) and summary["eval"]["episodes"]["value"] == 8
    )


def test_train_refuses_several_runs_before_making_a_directory(tmp_path):
    with pytest.raises(ValueError, match=r"train\(\) trains one run; use train_runs\(\)"):
        train(TrainArgs(algo="sac", seeds=("0-1",), total_env_steps=64, out=str(tmp_path), **TINY))
    with pytest.raises(ValueError, match=r"train\(\) resumes one run"):
        train(TrainArgs(resume=(str(tmp_path / "a"), str(tmp_path / "b")), progress=False))
    assert list(tmp_path.iterdir()) == []


def test_short_run_logs_checkpoints_and_stays_finite(out):
    """Improved SAC; its two switches are checked by the resume test below."""
    algo = "improved_sac"
    args = TrainArgs(algo=algo, total_env_steps=480, out=str(out), checkpoint_every=2, **TINY)
    summary = train(args)
    run = out / f"{algo}_empty_s0"
    log = rows(run)
    assert [r["iteration"] for r in log] == list(range(1, len(log) + 1)) and len(log) == 4
    for key in ("loss/critic", "loss/actor", "alpha", "lr_multiplier", "weight/w1", "env_steps"):
        assert all(np.isfinite(r[key]) for r in log), key
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "4"]
    assert (run / "policy.msgpack").exists()
    final = strict_load(run / "final.json")
    assert final == json.loads(json_text(summary))  # NaN written as null
    assert any(r["episode/return"] is None for r in log)  # no episode ended: null, not NaN
    for line in (run / "metrics.jsonl").read_text().splitlines():
        strict_load_text(line)
    strict_load(run / "config.json")
    strict_load(run / "test_episodes.json")
    assert final["eval"]["episodes"]["value"] == 8
    rates = sum(final["eval"][f"{k}_rate"]["value"] for k in ("success", "collision", "timeout"))
    assert rates == pytest.approx(1.0)
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == algo and config["num_envs"] == 8


def test_resume_equals_uninterrupted_run(out, caplog):
    common = dict(algo="improved_sac", out=str(out), checkpoint_every=3, **TINY)
    train(TrainArgs(total_env_steps=640, name="whole", **common))  # 160 prefill + 6 x 80
    train(TrainArgs(total_env_steps=400, name="split", **common))  # 3 iterations
    with caplog.at_level(logging.DEBUG, logger="jax._src.dispatch"):
        train(TrainArgs(resume=str(out / "split"), total_env_steps=640, progress=False))
    # Restored arrays are committed to a device, fresh ones are not: before 0.3.2 the jitted
    # iteration compiled twice more on every resume (restored, then all-committed outputs).
    compiled = [r.getMessage() for r in caplog.records if "XLA compilation of" in r.getMessage()]
    assert not [m for m in compiled if "jit(train_iteration)" in m], compiled
    whole, split = rows(out / "whole"), rows(out / "split")
    assert len(whole) == len(split) == 6
    drop = ("wall_time", "env_steps_per_s")
    for a, b in zip(whole, split, strict=True):
        assert {k: v for k, v in a.items() if k not in drop} == {
            k: v for k, v in b.items() if k not in drop
        }
    assert any(r["weight/w1"] != 0.5 for r in whole)  # improved_sac: adaptive weighting
    assert any(r["lr_multiplier"] != 1.0 for r in whole)  # and adaptive learning rate
    assert (out / "whole" / "policy.msgpack").read_bytes() == (
        out / "split" / "policy.msgpack"
    ).read_bytes()


def test_resume_applies_new_rates_budget_and_cadence_and_records_them(out):
    """A resume may change the rates (written into the restored optimiser state), the
    budget, the checkpoint cadence and the test episodes; config.json records each change."""
    common = dict(algo="improved_sac", out=str(out), checkpoint_every=3, **TINY)
    train(TrainArgs(total_env_steps=400, name="retuned", **common))  # 3 iterations
    run = out / "retuned"
    given = {"resume", "total_env_steps", "actor_lr", "critic_lr", "checkpoint_every",
             "eval_episodes", "progress"}  # fmt: skip
    args = TrainArgs(resume=str(run), total_env_steps=720, actor_lr=1e-4, critic_lr=2e-4,
                     checkpoint_every=2, eval_episodes=4, progress=False)  # fmt: skip
    (outcome,) = train_runs(args, given)
    log = rows(run)
    assert [r["iteration"] for r in log] == [1, 2, 3, 4, 5, 6, 7]
    for r in log:  # the actor's step size is eta_0 times the adaptive multiplier
        eta_0 = 3e-4 if r["iteration"] <= 3 else 1e-4
        assert r["actor_lr"] == pytest.approx(eta_0 * r["lr_multiplier"], rel=1e-5)
    config = strict_load(run / "config.json")
    assert config["actor_lr"] == 1e-4 and config["total_env_steps"] == 720
    assert config["resume_changes"] == [{
        "iteration": 3,
        "total_env_steps": {"from": 400, "to": 720},
        "actor_lr": {"from": 3e-4, "to": 1e-4},
        "critic_lr": {"from": 3e-4, "to": 2e-4},
        "checkpoint_every": {"from": 3, "to": 2},
        "eval_episodes": {"from": 8, "to": 4},
    }]  # fmt: skip
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [4, 6, 7]  # every 2 from the resume and the last, 3 kept
    assert outcome.summary["eval"]["episodes"]["value"] == 4


def test_resume_refuses_a_setting_it_cannot_change_and_leaves_the_run(out, monkeypatch, capsys):
    run = out / "retuned_refused"
    run.mkdir()
    config = resolve(TrainArgs(algo="improved_sac", **TINY))  # a run directory, before training
    (run / "config.json").write_text(json_text(config, indent=2))
    before = (run / "config.json").read_bytes()
    errors = []
    for argv, message in [
        (["--scene", "dense", "--actor-lr", "1e-4"], "error: --scene cannot change on --resume"),
        (["--clip-eps=0.3"], "error: --clip-eps cannot change on --resume"),
        (["--learning-rate", "1e-3"], "--learning-rate does not apply to algorithm 'improved_sac'"),
        (["--sim2real"], "error: --sim2real cannot change on --resume"),
    ]:
        assert run_script("train", ["--resume", run, *argv, "--no-progress"], monkeypatch) == 2
        errors.append(capsys.readouterr().err.strip())
        assert len(errors[-1].splitlines()) == 1 and message in errors[-1], errors[-1]
    assert "(a resume may change --total-episodes, --total-env-steps, --actor-lr" in errors[0]
    assert (run / "config.json").read_bytes() == before


def test_given_flags_reads_the_command_line_forms():
    argv = ["--resume", "runs/a", "--actor-lr=1e-4", "--no-progress", "--eval-episodes", "5"]
    args = TrainArgs()
    assert given_flags(args, argv) == {"resume", "actor_lr", "progress", "eval_episodes"}
    changed = TrainArgs(resume=("runs/a",), critic_lr=1e-3)
    assert given_flags(changed) == {"resume", "critic_lr"}


def full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_at_a_checkpoint_is_one_line_and_the_run_resumes(out, monkeypatch, capsys):
    import orbax.checkpoint as ocp

    save = ocp.CheckpointManager.save

    def sixth_fails(self, step, **kwargs):
        return full_disk() if step >= 6 else save(self, step, **kwargs)

    monkeypatch.setattr(ocp.CheckpointManager, "save", sixth_fails)
    argv = ["--algo", "improved_sac", "--scene", "empty", "--preset", "smoke", "--eval-episodes",
            "8", "--no-progress", "--total-env-steps", "640", "--checkpoint-every", "3",
            "--out", out, "--name", "disk_full_checkpoint"]  # fmt: skip
    assert run_script("train", argv, monkeypatch) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    run = out / "disk_full_checkpoint"
    assert err.startswith(f"error: cannot write checkpoint 6 in {run / 'checkpoints'}")
    assert "(No space left on device); the checkpoints before it are kept" in err
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == ["3"]
    monkeypatch.setattr(ocp.CheckpointManager, "save", save)  # space freed
    assert run_script("train", ["--resume", run, "--no-progress"], monkeypatch) == 0
    assert "resuming" in capsys.readouterr().err and (run / "final.json").exists()


def test_a_full_disk_at_the_policy_is_one_line_and_a_resume_writes_it(out, monkeypatch, capsys):
    write_bytes = pathlib.Path.write_bytes

    def policy_fails(self, data):
        return full_disk() if self.name == "policy.msgpack.tmp" else write_bytes(self, data)

    monkeypatch.setattr(pathlib.Path, "write_bytes", policy_fails)
    argv = ["--algo", "improved_sac", "--scene", "empty", "--preset", "smoke", "--eval-episodes",
            "8", "--no-progress", "--total-env-steps", "400", "--checkpoint-every", "3",
            "--out", out, "--name", "disk_full_policy"]  # fmt: skip
    assert run_script("train", argv, monkeypatch) == 2
    run = out / "disk_full_policy"
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == (f"error: cannot write {run / 'policy.msgpack'} (No space left on device); "
                   "the files written before it are kept")  # fmt: skip
    assert not (run / "policy.msgpack.tmp").exists() and not (run / "final.json").exists()
    monkeypatch.setattr(pathlib.Path, "write_bytes", write_bytes)
    assert run_script("train", ["--resume", run, "--no-progress"], monkeypatch) == 0
    assert (run / "policy.msgpack").exists() and (run / "final.json").exists()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c.update(num_envs="eight"), "setting 'num_envs' has the wrong type: 'eight'"),
        (lambda c: c.pop("batch_size"), "lacks the setting 'batch_size'"),
        (lambda c: c.pop("hidden"), "lacks the setting 'hidden'"),
        (lambda c: c.update(learn_alpha="yes"), "'learn_alpha' has the wrong type: 'yes'"),
        (lambda c: c.update(algo=3), "setting 'algo' must be a name, got 3"),
    ],
)
def test_a_hand_edited_config_names_the_setting(tmp_path, edit, message):
    from adasac_jax.checkpoint import CheckpointError

    config = dict(resolve(TrainArgs(algo="improved_sac", **TINY)))
    edit(config)
    (tmp_path / "config.json").write_text(json_text(config))
    with pytest.raises(CheckpointError, match=re.escape(message)):
        read_config(tmp_path)


def tensorboard_scalars(run_dir):
    """{tag: [(step, value)]} from the TFRecord event files of run_dir/tensorboard."""
    import struct

    from tensorboardX.proto.event_pb2 import Event

    scalars = {}
    for path in sorted((run_dir / "tensorboard").glob("events.out.tfevents.*")):
        data = path.read_bytes()
        offset = 0
        while offset < len(data):
            (length,) = struct.unpack("<Q", data[offset : offset + 8])
            event = Event.FromString(data[offset + 12 : offset + 12 + length])
            offset += 12 + length + 4  # length, its CRC, the record, its CRC
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
    return scalars


def test_tensorboard_events_hold_every_logged_scalar(out):
    args = TrainArgs(algo="improved_sac", total_env_steps=400, out=str(out), name="board",
                     tensorboard=True, **TINY)  # fmt: skip
    train(args)
    log = rows(out / "board")
    scalars = tensorboard_scalars(out / "board")
    assert scalars["loss/critic"] == [
        (r["env_steps"], pytest.approx(r["loss/critic"], rel=1e-6)) for r in log
    ]
    assert {"loss/actor", "alpha", "lr_multiplier", "weight/w1", "actor_lr"} <= set(scalars)
    assert "episode/return" not in scalars or all(
        np.isfinite(v) for _, v in scalars["episode/return"]
    )


BASELINE_KEYS = {"ppo": ("loss/policy", "loss/value", "entropy", "approx_kl"),
                 "qlearning": ("loss/td", "q_mean", "epsilon")}  # fmt: skip


@pytest.mark.parametrize("algo", ["ppo", "qlearning"])
def test_baseline_runs_checkpoints_and_resumes_exactly(out, algo):
    """One compile per algorithm: a 6-iteration run, and the same run split 3 + resumed 3."""
    common = dict(algo=algo, out=str(out), checkpoint_every=3, **TINY)
    per_iteration = 80
    start = 0 if algo == "ppo" else 160  # Q-learning prefills 160 random transitions first
    whole_summary = train(
        TrainArgs(total_env_steps=start + 6 * per_iteration, name=f"{algo}_whole", **common)
    )
    train(TrainArgs(total_env_steps=start + 3 * per_iteration, name=f"{algo}_split", **common))
    train(TrainArgs(resume=str(out / f"{algo}_split"), total_env_steps=start + 6 * per_iteration,
                    progress=False))  # fmt: skip
    whole, split = rows(out / f"{algo}_whole"), rows(out / f"{algo}_split")
    assert [r["iteration"] for r in whole] == list(range(1, 7))
    for key in (*BASELINE_KEYS[algo], "env_steps", "grad_steps"):
        assert all(np.isfinite(r[key]) for r in whole), key
    assert all(r["weight/w1"] == pytest.approx(0.5) for r in whole)  # fixed reward weights
    drop = ("wall_time", "env_steps_per_s")
    assert [{k: v for k, v in r.items() if k not in drop} for r in whole] == [
        {k: v for k, v in r.items() if k not in drop} for r in split
    ]
    assert (out / f"{algo}_whole" / "policy.msgpack").read_bytes() == (
        out / f"{algo}_split" / "policy.msgpack"
    ).read_bytes()
    steps = sorted(int(p.name) for p in (out / f"{algo}_whole" / "checkpoints").iterdir()
                   if p.name.isdigit())  # fmt: skip
    assert steps == [3, 6]
    has_buffer = (out / f"{algo}_whole" / "checkpoints" / "6" / "buffer").is_dir()
    assert has_buffer == (algo == "qlearning")
    rates = sum(whole_summary["eval"][f"{k}_rate"]["value"] for k in ("success", "collision",
                                                                      "timeout"))  # fmt: skip
    assert rates == pytest.approx(1.0)


def train_command(out, name, *extra):
    cmd = [sys.executable, str(ROOT / "train.py"), "--algo", "improved_sac", "--out", str(out),
           "--name", name, "--total-env-steps", "100000", *extra]  # fmt: skip
    for key, value in TINY.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            cmd.append(flag if value else flag.replace("--", "--no-", 1))
        elif isinstance(value, tuple):
            cmd += [flag, *map(str, value)]
        else:
            cmd += [flag, str(value)]
    return cmd


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_checkpoints_and_says_how_to_continue(out, sig):
    """Ctrl-C or a scheduler's SIGTERM: the iteration in flight finishes, every seed is
    checkpointed where it stands, one line says how to continue, status 130, no traceback."""
    name = f"stopped_{sig.name}"
    run = out / name
    cmd = train_command(out, name, "--checkpoint-every", "1000")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    deadline = time.time() + 600
    while time.time() < deadline:
        if (run / "metrics.jsonl").exists() and len(rows(run)) >= 2:
            break
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and f"continue with python train.py --resume {run}" in err
    steps = [int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()]
    assert steps == [len(rows(run))]  # the stop's checkpoint, at the last logged iteration
    assert not (run / "final.json").exists()


def test_sigkill_during_training_resumes(out):
    run = out / "killed"
    cmd = train_command(out, "killed", "--checkpoint-every", "1")
    cache = str(out / "killed-xla-cache")  # the suite runs without one (conftest.py)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": cache}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600
    while time.time() < deadline:
        done = (
            [p for p in (run / "checkpoints").glob("*") if p.name.isdigit()] if run.exists() else []
        )
        if len(done) >= 2:
            break
        time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(done) >= 2, "no checkpoint appeared"
    killed_at = max(int(p.name) for p in (run / "checkpoints").glob("*") if p.name.isdigit())
    resume = [sys.executable, str(ROOT / "train.py"), "--resume", str(run),
              "--total-env-steps", str(160 + (killed_at + 2) * 80), "--no-progress"]  # fmt: skip
    # the resume loads the killed run's compiled iteration from the persistent compile cache:
    # the restored state is committed to its device as a fresh one is, so both lower to the
    # same program
    logged = {**env, "JAX_LOG_COMPILES": "1"}
    result = subprocess.run(resume, env=logged, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "cache hit for 'jit_train_iteration'" in result.stderr, result.stderr[-3000:]
    log = rows(run)
    iterations = [r["iteration"] for r in log]
    assert iterations == list(range(1, len(log) + 1)) and iterations[-1] >= killed_at + 2
    assert (run / "final.json").exists()


def test_divergence_stops_with_named_quantity_and_keeps_checkpoint(out):
    args = TrainArgs(
        algo="improved_sac", total_env_steps=4000, out=str(out), name="diverge",
        checkpoint_every=1,
        **TINY, actor_lr=1e30, critic_lr=1e30,
    )  # fmt: skip
    with pytest.raises(TrainingDiverged, match=r"non-finite .* at iteration \d+") as err:
        train(args)
    diverged_at = int(str(err.value).split("at iteration ")[1].split(";")[0])
    saved = [int(p.name) for p in (out / "diverge" / "checkpoints").glob("*") if p.name.isdigit()]
    assert all(step < diverged_at for step in saved)  # the bad state was never saved
    if saved:  # how to go on from it, with rates a tenth of the run's
        assert f"python train.py --resume {out / 'diverge'} --actor-lr 1e+29" in str(err.value)
    else:
        assert f"no checkpoint was written yet: remove {out / 'diverge'}" in str(err.value)
    assert "parameters" in str(err.value) or "loss" in str(err.value)


def run_cli(*argv, cwd):
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *argv, "--no-progress"],
        capture_output=True, text=True, cwd=cwd, env={**os.environ, "JAX_PLATFORMS": "cpu"},
        timeout=300,
    )  # fmt: skip


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--algo", "dqn"], "unknown algorithm 'dqn'"),
        (["--scene", "moon"], "unknown scene 'moon'"),
        (["--num-envs", "-4"], "num_envs must be positive, got -4"),
        (["--actor-lr", "0"], "actor_lr must be > 0 and finite, got 0.0"),
        (
            ["--batch-size", "512", "--buffer-size", "256"],
            "batch_size=512 is larger than buffer_size=256",
        ),
        (["--resume", "nowhere"], "no run to resume at nowhere"),
        (["--algo", "sac", "--clip-eps", "0.1"], "--clip-eps does not apply to algorithm 'sac'"),
        (["--algo", "ppo", "--actor-lr", "1e-3"], "--actor-lr does not apply to algorithm 'ppo'"),
        (
            ["--algo", "ppo", "--num-envs", "6", "--num-minibatches", "5"],
            "num_envs * steps_per_iteration = 192 is not divisible by num_minibatches=5",
        ),
        (
            ["--algo", "qlearning", "--learning-rate", "-1"],
            "learning_rate must be > 0 and finite, got -1.0",
        ),
        (["--algo", "qlearning", "--eps-end", "1.5"], "eps_end must be in [0, 1], got 1.5"),
        (["--activation", "gelu"], "unknown activation 'gelu'; choose one of relu, swish"),
        (["--critic-lr", "inf"], "critic_lr must be > 0 and finite, got inf"),
        (["--seed", "-1"], "seed must be an integer in [0, 2147483647], got -1"),
        (["--seeds", "0-x"], "bad seed '0-x'"),
        (["--seeds", "0-2", "1"], "a seed is given twice"),
        (["--lr-mode", "fancy"], "lr_mode must be one of paper, compounding, got 'fancy'"),
        (["--preset", "cpu", "--lr-window", "3"], "lr_window must be 0 or a positive multiple"),
        (["--algo", "sac", "--reward-weights", "0.5", "0.5", "0.5"], "fixed weights must be"),
        (["--reward-weights", "0.4", "0.2", "0.4"], "the adaptive weighting moves them itself"),
        (["--algo", "sac", "--reward-weighting", "adaptive"], "--algo sac_ar is SAC with the"),
        (["--eval-every", "-1"], "eval_every must be 0 (off) or positive, got -1"),
        (["--robustness-scenes", "moon"], "unknown scene 'moon'"),
        (["--resume-from", "3"], "--resume-from needs --resume RUN_DIR"),
    ],
)
def test_bad_input_one_line_error(tmp_path, argv, message, monkeypatch, capsys):
    """train.py's main() in this process (the command line itself: the next test)."""
    monkeypatch.chdir(tmp_path)
    assert run_script("train", [*argv, "--out", tmp_path, "--no-progress"], monkeypatch) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1  # one line
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_existing_run_and_corrupt_checkpoint_untouched(out, tmp_path, monkeypatch, capsys):
    """The first refusal through the command line, the rest through main() in this process
    (sharing the short run's compiled program)."""

    def main(*argv):
        code = run_script("train", [*argv, "--no-progress"], monkeypatch)
        return code, capsys.readouterr().err

    run = out / "improved_sac_empty_s0"  # finished by the short-run test above
    if not run.exists():
        pytest.skip("needs the short run of this module")
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    result = run_cli("--algo", "improved_sac", "--scene", "empty", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 2 and "already exists" in result.stderr
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before

    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{not json")
    code, err = main("--resume", str(broken))
    assert code == 2 and "corrupt" in err and "Traceback" not in err
    assert (broken / "config.json").read_text() == "{not json"

    import shutil

    def damage(run_dir, step):
        for f in (run_dir / "checkpoints" / str(step) / "state").rglob("*"):
            if f.is_file() and f.stat().st_size > 100:
                f.write_bytes(f.read_bytes()[:50])

    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [2, 4]
    damaged = tmp_path / "damaged"  # every checkpoint corrupt: an error, nothing moved
    shutil.copytree(run, damaged)
    for step in steps:
        damage(damaged, step)
    code, err = main("--resume", str(damaged))
    assert code == 2 and "corrupt" in err, err[-1500:]
    assert "Traceback" not in err
    assert sorted(p.name for p in (damaged / "checkpoints").iterdir() if "_" not in p.name) == [
        "2",
        "4",
    ]

    newest = tmp_path / "newest"  # the latest corrupt: named, moved aside, the older one used
    shutil.copytree(run, newest)
    damage(newest, 4)
    code, err = main("--resume", str(newest))
    assert code == 0, err[-1500:]
    assert "resuming from checkpoint 2, the newest intact one" in err
    assert (newest / "checkpoints" / "corrupt_4").is_dir()
    assert [r["iteration"] for r in rows(newest)] == [1, 2, 3, 4]

    back = tmp_path / "back"  # --resume-from an older checkpoint: later ones moved aside
    shutil.copytree(run, back)
    code, err = main("--resume", str(back), "--resume-from", "2")
    assert code == 0, err[-1500:]
    assert "resuming" in err and (back / "checkpoints" / "abandoned_4").is_dir()
    code, err = main("--resume", str(back), "--resume-from", "7")
    assert code == 2 and "no checkpoint 7 in" in err


# Seeds as a batch axis through train.py's loop (tests/test_seeds.py checks every algorithm on
# the probe envs): seed k of a 4-seed program is the one-seed run of seed k. The seeds get
# different budgets, so the program masks finished seeds while the others go on.
SEED_BUDGETS = (400, 560, 400, 480)
CLOSE = dict(rtol=1e-4, atol=1e-5)


def comparable(row):
    return {k: v for k, v in row.items() if k not in ("wall_time", "env_steps_per_s")}


def assert_rows_close(a_rows, b_rows):
    assert [r["iteration"] for r in a_rows] == [r["iteration"] for r in b_rows]
    for a, b in zip(a_rows, b_rows, strict=True):
        a, b = comparable(a), comparable(b)
        assert a.keys() == b.keys()
        for key in a:
            if a[key] is None or b[key] is None:  # null: no episode ended in the iteration
                assert a[key] == b[key], key
            else:
                np.testing.assert_allclose(a[key], b[key], err_msg=key, **CLOSE)


def policy_leaves(run_dir):
    import flax.serialization
    import jax

    saved = flax.serialization.msgpack_restore((run_dir / "policy.msgpack").read_bytes())
    return jax.tree.leaves(saved["params"])


def four_seeds(out, name, budgets, checkpoint_every=20):
    from adasac_jax.config import resolve
    from adasac_jax.loop import train_group
    from adasac_jax.run_dir import create_runs

    base = resolve(TrainArgs(algo="improved_sac", checkpoint_every=checkpoint_every, **TINY))
    cfgs = [{**base, "seed": s, "total_env_steps": b} for s, b in enumerate(budgets)]
    return train_group(create_runs(out, cfgs, [f"{name}_s{s}" for s in range(4)]), False)


def test_seed_k_of_a_four_seed_program_is_the_single_seed_run(out):
    """Seeds 0 and 2 train 3 iterations, seeds 1 and 3 train 5 and 4. The batched matmuls
    round differently from the one-seed ones (about 1e-6 relative at iteration 1), and the
    contact-rich env amplifies that about tenfold per iteration, so the first 3 iterations
    (and seeds 0 and 2's policies) are compared to float tolerance, the later ones by their
    counters; the probe envs of tests/test_seeds.py agree over every iteration."""
    for seed, budget in enumerate(SEED_BUDGETS):
        train(TrainArgs(algo="improved_sac", seed=seed, total_env_steps=budget, out=str(out),
                        name=f"one_s{seed}", **TINY))  # fmt: skip
    outcomes = four_seeds(out, "four", SEED_BUDGETS)
    assert [o.seed for o in outcomes] == [0, 1, 2, 3] and all(o.error is None for o in outcomes)
    for seed, budget in enumerate(SEED_BUDGETS):
        one, four = out / f"one_s{seed}", out / f"four_s{seed}"
        assert_rows_close(rows(one)[:3], rows(four)[:3])
        counters = ("iteration", "env_steps", "grad_steps")
        assert [[r[k] for k in counters] for r in rows(one)] == [
            [r[k] for k in counters] for r in rows(four)
        ]
        assert rows(four)[-1]["env_steps"] == budget  # masked once its budget was reached
        if len(rows(one)) == 3:
            for a, b in zip(policy_leaves(one), policy_leaves(four), strict=True):
                np.testing.assert_allclose(a, b, **CLOSE)
            final_one = json.loads((one / "final.json").read_text())
            final_four = json.loads((four / "final.json").read_text())
            assert final_one["eval"]["success_rate"] == final_four["eval"]["success_rate"]
        final_four = json.loads((four / "final.json").read_text())
        assert final_four["seeds_in_program"] == 4 and final_four["grad_steps"] > 0
        episodes = json.loads((four / "test_episodes.json").read_text())
        assert len(episodes["eval"]["success"]) == TINY["eval_episodes"]
    assert not np.allclose(policy_leaves(out / "four_s0")[0], policy_leaves(out / "four_s2")[0])


def test_multi_seed_resume_equals_the_uninterrupted_program(out):
    """Four seeds stop early and resume together; seed 1 resumes from an older checkpoint
    than the others (as after a kill between two seeds' saves). The same 4-seed program
    uninterrupted (the test above's) gives the same bytes."""
    import shutil

    from adasac_jax.loop import train_group
    from adasac_jax.trainer import open_resume

    if not (out / "four_s0" / "final.json").exists():
        four_seeds(out, "four", SEED_BUDGETS)
    four_seeds(out, "split", (320,) * 4, checkpoint_every=1)
    shutil.rmtree(out / "split_s1" / "checkpoints" / "2")  # seed 1 back to iteration 1
    resumed = []
    for seed, budget in enumerate(SEED_BUDGETS):
        cfg = open_resume(out / f"split_s{seed}")
        resumed.append((out / f"split_s{seed}", {**cfg, "total_env_steps": budget}, True))
    train_group(resumed, progress=False)
    for seed in range(4):
        whole, split = rows(out / f"four_s{seed}"), rows(out / f"split_s{seed}")
        assert [comparable(r) for r in whole] == [comparable(r) for r in split]
        assert (out / f"four_s{seed}" / "policy.msgpack").read_bytes() == (
            out / f"split_s{seed}" / "policy.msgpack"
        ).read_bytes()


def test_training_and_validation_never_draw_test_layouts(out, monkeypatch):
    from adasac_jax import layouts, loop

    drawn = []
    real_keys, real_tests = layouts.episode_keys, loop.final_tests

    def spy_keys(split, episodes):
        drawn.append(split)
        return real_keys(split, episodes)

    def spy_tests(*args, **kwargs):
        drawn.append("final tests")
        return real_tests(*args, **kwargs)

    monkeypatch.setattr(layouts, "episode_keys", spy_keys)
    monkeypatch.setattr(loop, "final_tests", spy_tests)
    summary = train(TrainArgs(algo="improved_sac", total_env_steps=640, eval_every=2,
                              validation_episodes=8, validation_last=2, out=str(out),
                              name="validated", **TINY))  # fmt: skip
    end = drawn.index("final tests")
    assert set(drawn[:end]) == {"validation"} and set(drawn[end + 1 :]) == {"test"}
    log = rows(out / "validated")
    assert [r["iteration"] for r in log if "validation/success" in r] == [2, 4, 6]
    assert summary["validation"]["iterations"] == [4, 6]
    mean = np.mean([r["validation/success"] for r in log if r["iteration"] in (4, 6)])
    assert summary["validation"]["success_rate"] == pytest.approx(mean)


def test_out_that_is_a_file_is_a_one_line_error(tmp_path):
    (tmp_path / "README.md").write_text("keep me")
    result = run_cli("--preset", "smoke", "--out", str(tmp_path / "README.md"), cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "cannot create run directory" in result.stderr and "Not a directory" in result.stderr
    assert (tmp_path / "README.md").read_text() == "keep me"
