"""The Gymnasium interfaces (envs/gym.py): Gymnasium's own env checker on the single env, and
the vector env's same-step autoreset with the final observation in `info`."""

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import envs.gym  # noqa: E402,F401  (registers the ids)

BEAMS = 24


def test_the_single_env_passes_gymnasiums_checker_and_is_seeded():
    env = gymnasium.make("AdaSacNav-empty-v0")
    check_env(env.unwrapped, skip_render_check=True)
    first, _ = env.reset(seed=7)
    again, _ = env.reset(seed=7)
    np.testing.assert_array_equal(first, again)
    assert first.shape == (BEAMS + 7,) and first.dtype == np.float32
    obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
    assert env.observation_space.contains(obs) and isinstance(reward, float)
    assert set(info) == {"success", "collision", "timeout", "distance_to_goal"}
    with pytest.raises(ValueError, match="actions must be finite with shape"):
        env.unwrapped.step(np.array([np.nan, 0.0]))


def test_the_vector_env_resets_in_the_same_step_and_keeps_the_final_observation():
    vec = gymnasium.make_vec("AdaSacNav-empty-v0", num_envs=4,
                             vectorization_mode="vector_entry_point")  # fmt: skip
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (4, BEAMS + 7) and vec.single_action_space.shape == (2,)
    rng = np.random.default_rng(0)
    for _ in range(400):  # episodes end by the 300-step limit at the latest
        obs, reward, terminated, truncated, info = vec.step(rng.uniform(-1, 1, (4, 2)))
        assert reward.shape == (4,) and terminated.dtype == bool
        done = terminated | truncated
        if done.any():
            break
    assert done.any()
    np.testing.assert_array_equal(info["_final_obs"], done)
    outcome = np.stack([info["final_info"][k] for k in ("success", "collision", "timeout")])
    assert (outcome[:, done].sum(axis=0) == 1).all()  # each ended episode ends one way
    for i in np.nonzero(done)[0]:
        previous_command = info["final_obs"][i, BEAMS + 5 : BEAMS + 7]
        assert np.abs(previous_command).sum() > 0  # the ended episode's last step
        np.testing.assert_array_equal(obs[i, BEAMS + 3 : BEAMS + 7], 0.0)  # a new first step
