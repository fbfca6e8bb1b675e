"""The researcher's workflow end to end on tiny MJX runs: experiments.py (train over seeds,
resume, tabulate), eval.py on a finished run, and the learning-curve notebook.

The commands run in this process so that they share the programs test_train.py compiled for
the same smoke configs.
"""

import csv
import importlib.metadata
import importlib.util
import json
import pathlib
import shutil

import pytest
from conftest import run_script

import adasac_jax

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("experiment")
    argv = ["table2", "--preset", "smoke", "--seeds", "0-1", "--scene", "empty",
            "--eval-episodes", "8", "--validation-episodes", "8", "--robustness-scenes",
            "static", "--arms", "improved_sac", "ppo", "--no-progress", "--runs", tmp / "runs",
            "--results", tmp / "results", "--window", "2"]  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        assert run_script("experiments", argv, mp) == 0
    return tmp, argv


def test_table_files_are_well_formed(experiment):
    tmp, _ = experiment
    out = tmp / "results" / "table2_smoke_empty"
    text = (out / "table.md").read_text()
    assert "Command: `python experiments.py table2 --preset smoke" in text
    tabulated = next(line for line in text.splitlines() if line.startswith("Tabulated on:"))
    assert "device: cpu" in tabulated and " cores, jax " in tabulated  # report.hardware's line
    lines = [line for line in text.splitlines() if line.startswith("| ")]
    assert lines[0].startswith("| arm | seeds | test success %")
    assert lines[1].startswith("| PPO | 2 |") and lines[2].startswith("| Improved SAC | 2 |")
    assert "(n = 2, no interval)" in lines[1]  # two seeds: no interval
    assert "85.6, 526, 92.75" in lines[1]  # the paper's numbers beside ours
    assert "Paired differences in test success" in text and "Holm-corrected" in text
    assert "Adaptive learning rate: the multiplier" in text  # improved SAC's quantiles
    assert "Sensitivity of convergence episodes" in text
    with (out / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["arm"], r["seed"]) for r in rows] == [
        ("improved_sac", "0"),
        ("improved_sac", "1"),
        ("ppo", "0"),
        ("ppo", "1"),
    ]
    for r in rows:
        assert 0.0 <= float(r["success"]) <= 1.0 and 0.0 <= float(r["success_static"]) <= 1.0
        assert float(r["env_steps"]) >= 960 and int(r["grad_steps"]) > 0
        assert r["validation_success"] != ""  # the mean of the last validation evaluations
    assert all(r["success_stochastic"] != "" for r in rows if r["arm"] == "ppo")
    for run in ("improved_sac_s0", "ppo_s1"):  # per-run data beside the table
        final = json.loads((out / "runs" / run / "final.json").read_text())
        assert final["commit"] is None or len(final["commit"]) >= 40
        installed = importlib.metadata.version("adasac_jax")
        assert final["version"] == adasac_jax.__version__ == installed
        assert final["hardware"].startswith("device: cpu ")
        assert (out / "runs" / run / "test_episodes.json").exists()
    for png in ("curves.png", "bars.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    meta = json.loads((out / "meta.json").read_text())
    assert meta["seeds_finished"] == {"improved_sac": 2, "ppo": 2} and meta["seeds"] == [0, 1]
    assert meta["run_versions"] == [adasac_jax.__version__] and "report_commit" in meta
    assert meta["run_hardware"] == [final["hardware"]] and "Runs trained at" in text


def test_rerun_skips_finished_runs_and_resumes_unfinished(experiment, monkeypatch):
    tmp, argv = experiment
    runs = tmp / "runs"
    finished = {p: p.stat().st_mtime_ns for p in runs.glob("*/final.json")}
    assert len(finished) == 4
    (runs / "ppo_s1" / "final.json").unlink()  # as if killed after its last checkpoint
    assert run_script("experiments", argv, monkeypatch) == 0
    for path, mtime in finished.items():
        if path.parent.name != "ppo_s1":
            assert path.stat().st_mtime_ns == mtime  # not retrained
    assert (runs / "ppo_s1" / "final.json").exists()


def test_eval_writes_results_and_rejects_bad_input(experiment, monkeypatch, tmp_path, capsys):
    runs = experiment[0] / "runs"
    run = runs / "improved_sac_s0"
    assert run_script("eval", [run, "--episodes", "8", "--out", tmp_path], monkeypatch) == 0
    result = json.loads((tmp_path / "eval_empty.json").read_text())
    ev = result["eval"]
    assert ev["episodes"]["value"] == 8 and result["algo"] == "improved_sac"
    rates = sum(ev[f"{k}_rate"]["value"] for k in ("success", "collision", "timeout"))
    assert rates == pytest.approx(1.0)
    assert "| success rate |" in (tmp_path / "eval_empty.md").read_text()
    assert result["sim2real"] == {} and "sim-to-real settings: none" in capsys.readouterr().out

    argv = [run, "--episodes", "8", "--set", "lidar_dropout=0.5", "action_latency=1"]
    assert run_script("eval", [*argv, "--out", tmp_path], monkeypatch) == 0  # no retraining
    perturbed = json.loads(
        (tmp_path / "eval_empty_lidar_dropout-0.5_action_latency-1.json").read_text()
    )
    assert perturbed["sim2real"] == {"lidar_dropout": 0.5, "action_latency": 1}
    assert "sim-to-real settings: lidar_dropout=0.5, action_latency=1" in capsys.readouterr().out

    step = max(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    argv = [run, "--episodes", "8", "--checkpoint", step, "--stochastic", "--out", tmp_path]
    assert run_script("eval", argv, monkeypatch) == 0
    assert (tmp_path / f"eval_empty_ckpt{step}_stochastic.json").exists()

    argv = [run, "--episodes", "8", "--random", "--plot", "2", "--out", tmp_path]  # a baseline
    assert run_script("eval", argv, monkeypatch) == 0
    assert (tmp_path / "eval_empty_random_episodes.png").stat().st_size > 10_000
    random = json.loads((tmp_path / "eval_empty_random.json").read_text())
    assert random["algo"] == "random" and random["eval"]["episodes"]["value"] == 8

    mixed = tmp_path / "mixed"
    shutil.copytree(run, mixed)
    shutil.copy(runs / "ppo_s0" / "policy.msgpack", mixed / "policy.msgpack")
    capsys.readouterr()
    cases = [
        ([tmp_path / "nowhere"], "no run directory at"),
        ([run, "--scene", "moon"], "unknown scene 'moon'"),
        ([run, "--checkpoint", "999"], "no checkpoint 999 in"),
        ([run, "--episodes", "0"], "episodes must be positive, got 0"),
        ([mixed], "holds a ppo policy but the run's config says improved_sac"),
        ([run, "--split", "train"], "unknown layout set 'train'"),
        ([run, "--set", "bogus=1"], "unknown setting 'bogus=1'"),
        ([run, "--set", "lidar_dropout=2"], "lidar_dropout must be in [0, 1), got 2.0"),
    ]
    for argv, message in cases:
        assert run_script("eval", [*argv, "--out", tmp_path / "bad"], monkeypatch) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert not (tmp_path / "bad").exists()
    readme = tmp_path / "README.md"
    readme.write_text("not a folder")
    assert run_script("eval", [run, "--episodes", "8", "--out", readme / "x"], monkeypatch) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_notebook_executes(experiment, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    import nbformat

    tmp, _ = experiment
    monkeypatch.setenv("ADASAC_RUNS", str(tmp / "runs"))
    monkeypatch.setenv("ADASAC_RESULTS", str(tmp / "results" / "table2_smoke_empty"))
    monkeypatch.setenv("ADASAC_WINDOW", "2")
    nb = nbformat.read(ROOT / "notebooks" / "learning_curves.ipynb", as_version=4)
    nbclient.NotebookClient(
        nb, timeout=600, resources={"metadata": {"path": str(ROOT / "notebooks")}}
    ).execute()
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    outputs = "".join(str(o) for c in nb.cells for o in c.get("outputs", []))
    assert "improved_sac" in outputs and "ppo" in outputs


def test_python_api_loads_acts_and_evaluates_like_the_run(experiment):
    import jax
    import jax.numpy as jnp

    import adasac_jax
    from adasac_jax.checkpoint import CheckpointError

    run = experiment[0] / "runs" / "improved_sac_s0"
    policy = adasac_jax.load_policy(run)
    env = policy.make_env()
    obs = jax.jit(env.reset)(jax.random.PRNGKey(0)).obs
    action = policy(obs)
    assert action.shape == (2,) and bool(jnp.all(jnp.abs(action) <= 1))
    batch = policy(jnp.stack([obs] * 3))
    assert batch.shape == (3, 2) and jnp.allclose(batch[0], action)
    summary = adasac_jax.evaluate(policy, episodes=8)  # the run's own final test episodes
    final = json.loads((run / "final.json").read_text())
    assert summary["success_rate"] == final["eval"]["success_rate"]
    assert summary["collision_rate"] == final["eval"]["collision_rate"]
    assert adasac_jax.evaluate(policy, episodes=8, settings={}) == summary  # none were on
    with pytest.raises(ValueError, match=r"lidar_dropout must be in \[0, 1\), got 2.0"):
        adasac_jax.evaluate(policy, episodes=8, settings={"lidar_dropout": 2.0})
    with pytest.raises(CheckpointError, match="no run directory at"):
        adasac_jax.load_policy(run.parent / "nowhere")
    with pytest.raises(ValueError, match="needs a key"):
        adasac_jax.load_policy(run, deterministic=False)(obs)
