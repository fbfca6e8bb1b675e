"""physics_impl="warp": MuJoCo Warp, through MJX, steps the scene's physics. Warp has a CPU
back end, so these run wherever warp-lang is installed (pip install -e ".[warp]") and are
skipped elsewhere; the checks of what warp refuses need no warp."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adasac_jax
import envs
from envs.nav_env import physics_model_and_data

needs_warp = pytest.mark.skipif(
    importlib.util.find_spec("warp") is None,
    reason='warp-lang is not installed (pip install -e ".[warp]")',
)
BATCH, STEPS = 16, 60


def test_warp_refuses_per_episode_physics_and_an_unknown_back_end():
    with pytest.raises(ValueError, match="physics_impl='warp' takes no friction_range"):
        envs.SceneConfig(physics_impl="warp", friction_range=(0.5, 1.0)).validate()
    with pytest.raises(ValueError, match="physics_impl must be 'jax' or 'warp', got 'mjwarp'"):
        envs.SceneConfig(physics_impl="mjwarp").validate()


def test_warp_needs_the_batch_size_when_the_env_is_built():
    mj_model = envs.NavEnv(envs.SceneConfig()).mj_model
    with pytest.raises(ValueError, match="needs the batch size when the env is built"):
        physics_model_and_data(mj_model, "warp", batch_size=None)


def rollout(impl: str):
    env = envs.AutoReset(envs.NavEnv(envs.SceneConfig(physics_impl=impl), batch_size=BATCH))

    def run(keys):
        state = jax.vmap(env.reset)(keys)

        def body(state, t):
            turn = 0.3 * jnp.sin(0.1 * t + jnp.arange(BATCH))
            state = env.step_batch(state, jnp.stack([jnp.ones(BATCH), turn], -1))
            return state, (state.obs, state.reward, state.terminated, state.truncated)

        return jax.lax.scan(body, state, jnp.arange(STEPS))[1]

    return jax.device_get(jax.jit(run)(jax.random.split(jax.random.PRNGKey(3), BATCH)))


@pytest.fixture(scope="module")
def both():
    return rollout("jax"), rollout("warp")


@needs_warp
def test_warp_rollout_follows_the_jax_back_end(both):
    """The same batched, auto-resetting rollout of the dynamic scene on both back ends: every
    episode ends at the same step the same way; the robots' poses agree to millimetres and
    their speeds to a few percent (two solvers' rounding); a beam that grazes an edge may
    read another surface, the others agree."""
    (obs_j, rew_j, term_j, trunc_j), (obs_w, rew_w, term_w, trunc_w) = both
    assert term_j.sum() > 0  # some episodes end (and reset) inside the rollout
    np.testing.assert_array_equal(term_w, term_j)
    np.testing.assert_array_equal(trunc_w, trunc_j)
    beams = envs.SceneConfig().num_lidar_beams
    goal = slice(beams, beams + 3)  # distance to the goal and the bearing's sin and cos
    np.testing.assert_allclose(obs_w[..., goal], obs_j[..., goal], atol=1e-2)
    motion = slice(beams + 3, beams + 5)  # speed and yaw rate, as fractions of their limits
    np.testing.assert_allclose(obs_w[..., motion], obs_j[..., motion], atol=5e-2)
    lidar_close = np.abs(obs_w[..., :beams] - obs_j[..., :beams]) < 1e-2
    assert lidar_close.mean() > 0.99
    np.testing.assert_allclose(rew_w, rew_j, atol=0.1)


@needs_warp
def test_a_training_run_on_warp_is_finite_and_writes_its_policy(tmp_path):
    """train.py's programs (init, prefill, iterations, the evaluator) on warp data."""
    from adasac_jax.config import TrainArgs
    from adasac_jax.run_dir import read_config
    from adasac_jax.trainer import train

    summary = train(TrainArgs(algo="improved_sac", scene="empty", preset="smoke",
                              physics_impl="warp", eval_episodes=8, progress=False,
                              out=str(tmp_path), name="warp"))  # fmt: skip
    assert summary["env_steps"] > 0 and summary["grad_steps"] > 0
    assert np.isfinite(summary["eval"]["return"]["value"])
    assert (tmp_path / "warp" / "policy.msgpack").stat().st_size > 0
    assert read_config(tmp_path / "warp")["physics_impl"] == "warp"
    policy = adasac_jax.load_policy(tmp_path / "warp")  # the API and eval.py's way back in
    again = adasac_jax.evaluate(policy, episodes=8)
    assert again["success_rate"] == summary["eval"]["success_rate"]
