"""Seeds as a batch axis (adasac_jax/seeds.py) on the probe envs: seed k of a 4-seed program is
the one-seed program of seed k, for SAC, improved SAC, PPO and Q-learning, with seeds masked
at different iterations. (tests/test_train.py runs the same on the MJX env through train.py's
loop, checkpoints and resume.)"""

import dataclasses

import jax
import numpy as np
import pytest

import envs
from adasac_jax import seeds
from adasac_jax.dqn import DQNConfig, make_dqn
from adasac_jax.ppo import PPOConfig, make_ppo
from adasac_jax.probe_envs import DiscreteChain, Reach1D
from adasac_jax.sac import SACConfig, make_sac

OFFPOLICY = dict(num_envs=8, batch_size=32, buffer_size=800, hidden=(32, 32),
                 grad_updates_per_step=2, steps_per_iteration=5, learning_starts=64)  # fmt: skip
CASES = {
    "sac": (make_sac, SACConfig(**OFFPOLICY), Reach1D),
    "improved_sac": (make_sac, SACConfig(**OFFPOLICY, adaptive_lr=True, lr_window=4), Reach1D),
    "ppo": (
        make_ppo,
        PPOConfig(
            num_envs=8, steps_per_iteration=8, num_minibatches=2, update_epochs=2, hidden=(32, 32)
        ),
        Reach1D,
    ),  # fmt: skip
    "qlearning": (make_dqn, DQNConfig(**OFFPOLICY, eps_decay_steps=200), DiscreteChain),
}
ITERATIONS = (3, 6, 3, 5)
"""Iterations each of the four seeds trains; the program runs max(ITERATIONS) and masks."""
CLOSE = dict(rtol=1e-4, atol=1e-5)


@pytest.fixture(scope="module", params=list(CASES))
def runs(request):
    make, config, env_cls = CASES[request.param]
    algo = make(config, envs.AutoReset(env_cls()))
    init, prefill, iterate = (jax.jit(f) for f in (algo.init, algo.prefill, algo.train_iteration))
    alone = []
    for seed, iterations in enumerate(ITERATIONS):
        state = prefill(init(jax.random.PRNGKey(seed)))
        history = []
        for _ in range(iterations):
            state, metrics = iterate(state)
            history.append(jax.device_get(metrics))
        alone.append((state, history))
    batch = seeds.batch_seeds(algo)
    b_init, b_prefill, b_iterate = (jax.jit(f) for f in (batch.init, batch.prefill,
                                                         batch.train_iteration))  # fmt: skip
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in range(len(ITERATIONS))])
    state = b_prefill(b_init(keys), jax.numpy.ones(len(ITERATIONS), bool))
    together = []
    for t in range(max(ITERATIONS)):
        active = jax.numpy.array([t < n for n in ITERATIONS])
        state, metrics = b_iterate(state, active)
        together.append(jax.device_get(metrics))
    return request.param, alone, state, together


def test_seed_k_of_a_four_seed_program_is_the_one_seed_program(runs):
    name, alone, state, together = runs
    for k, (seed_state, history) in enumerate(alone):
        for t, metrics in enumerate(history):
            for key, value in metrics.items():
                np.testing.assert_allclose(together[t][key][k], value, err_msg=f"{name} {key}",
                                           **CLOSE)  # fmt: skip
        batched = seeds.take(state, k)
        for a, b in zip(jax.tree.leaves(seed_state), jax.tree.leaves(batched), strict=True):
            np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), **CLOSE)


def test_masked_seeds_stop_where_their_budget_ends(runs):
    name, alone, state, _ = runs
    for k, iterations in enumerate(ITERATIONS):
        counters = seeds.take(state.counters, k)
        assert int(counters.iteration) == iterations, name
        assert int(counters.env_steps) == int(alone[k][0].counters.env_steps)
    assert len({int(seeds.take(state.counters, k).env_steps) for k in range(4)}) > 1


def test_seeds_differ_from_each_other(runs):
    _, alone, _, _ = runs
    first = [np.asarray(leaf) for leaf in jax.tree.leaves(alone[0][0].policy_params)]
    second = [np.asarray(leaf) for leaf in jax.tree.leaves(alone[1][0].policy_params)]
    assert any(not np.allclose(a, b) for a, b in zip(first, second, strict=True))


NEW_RATES = {"sac": dict(actor_lr=1e-3, critic_lr=2e-3, alpha_lr=5e-4),
             "ppo": dict(learning_rate=1e-3), "qlearning": dict(learning_rate=1e-3)}  # fmt: skip


@pytest.mark.parametrize("name", list(NEW_RATES))
def test_rates_written_into_a_state_train_as_if_configured_from_the_start(name):
    """What a resume with --actor-lr (or --learning-rate) does: the rates are state, not
    program, so the old program on the rewritten state equals a program built with them."""
    make, config, env_cls = CASES[name]
    env = envs.AutoReset(env_cls())
    old, new = make(config, env), make(dataclasses.replace(config, **NEW_RATES[name]), env)
    key = jax.random.PRNGKey(3)
    states = []
    for algo, rates in ((old, NEW_RATES[name]), (new, {})):
        state = algo.set_learning_rates(jax.jit(algo.init)(key), rates)
        state, _ = jax.jit(algo.train_iteration)(jax.jit(algo.prefill)(state))
        states.append(state)
    assert set(old.learning_rates) == set(NEW_RATES[name])
    jax.tree.map(np.testing.assert_array_equal, *states)
    other = "learning_rate" if name == "sac" else "actor_lr"
    with pytest.raises(ValueError, match=f"{other} is not a learning rate of this algorithm"):
        old.set_learning_rates(states[0], {other: 1e-3})
