"""The validation and test layout sets: fixed, disjoint, and out of training's reach."""

import jax
import numpy as np
import pytest

import envs
from adasac_jax import layouts
from envs.layout import sample_layout


def episode_layouts(split: str, episodes: int, cfg) -> np.ndarray:
    """Each episode's layout as one row (start, goal, obstacles), drawn as the evaluator
    draws it: the episode key split into (reset, action), the reset key into (noise, layout)."""

    def one(key):
        reset_key = jax.random.split(key)[0]
        layout = sample_layout(jax.random.split(reset_key)[1], cfg)
        return jax.numpy.concatenate([layout.start_xy, layout.goal_xy, layout.obstacle_xy.ravel()])

    return np.asarray(jax.jit(jax.vmap(one))(layouts.episode_keys(split, episodes)))


@pytest.fixture(scope="module")
def sets():
    cfg = envs.default_config("dynamic")
    return episode_layouts("validation", 300, cfg), episode_layouts("test", 500, cfg)


def test_validation_and_test_layouts_are_disjoint(sets):
    validation, test = sets
    distance = np.linalg.norm(validation[:, None, :] - test[None, :, :], axis=-1)
    assert distance.min() > 1e-3  # no test layout is (even nearly) a validation layout
    assert len({tuple(r) for r in np.round(test, 6)}) == len(test)  # no repeats inside a set


def test_a_set_is_fixed_and_its_first_episodes_do_not_depend_on_its_size(sets):
    cfg = envs.default_config("dynamic")
    np.testing.assert_array_equal(episode_layouts("test", 100, cfg), sets[1][:100])


def test_no_training_key_is_a_layout_root():
    roots = {tuple(np.asarray(layouts.root_key(s)).tolist()) for s in layouts.SPLITS}
    assert len(roots) == 2
    for seed in (0, 1, 7, 1_000_003, layouts.MAX_SEED):
        key = tuple(np.asarray(jax.random.PRNGKey(seed)).tolist())
        assert key[0] == 0 and key not in roots  # a training key's first word is 0
    assert all(root[0] != 0 for root in roots)
    for bad in (-1, layouts.MAX_SEED + 1, 2.5, True):
        with pytest.raises(ValueError, match="seed must be an integer"):
            layouts.check_seed(bad)
    with pytest.raises(ValueError, match="unknown layout set 'train'"):
        layouts.root_key("train")
