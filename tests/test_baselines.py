"""PPO and Q-learning: their targets and losses by hand, and learning on pure-JAX probes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from adasac_jax import losses
from adasac_jax.algorithms import algorithm_config, preset_values
from adasac_jax.dqn import DQNConfig, DQNHyperparams, epsilon, make_dqn
from adasac_jax.networks import (
    QNetwork,
    ValueNetwork,
    tanh_gaussian_entropy,
    tanh_gaussian_log_prob,
)
from adasac_jax.normalizer import normalize
from adasac_jax.ppo import PPOConfig, make_ppo
from adasac_jax.probe_envs import ContinuousBandit, DiscreteChain, Reach1D


def gae_reference(reward, value, next_value, terminated, done, gamma, lam):
    steps, n = reward.shape
    adv = np.zeros((steps, n))
    for j in range(n):
        running = 0.0
        for t in reversed(range(steps)):
            delta = reward[t, j] + gamma * (1 - terminated[t, j]) * next_value[t, j] - value[t, j]
            running = delta + gamma * lam * (1 - done[t, j]) * running
            adv[t, j] = running
    return adv, adv + value


def test_gae_matches_python_loop():
    rng = np.random.default_rng(0)
    steps, n = 17, 5
    reward, value, next_value = (rng.normal(size=(steps, n)) for _ in range(3))
    terminated = rng.random((steps, n)) < 0.1
    truncated = (rng.random((steps, n)) < 0.1) & ~terminated
    done = terminated | truncated
    adv, ret = losses.gae(
        jnp.asarray(reward), jnp.asarray(value), jnp.asarray(next_value),
        jnp.asarray(terminated), jnp.asarray(done), 0.97, 0.9,
    )  # fmt: skip
    ref_adv, ref_ret = gae_reference(reward, value, next_value, terminated, done, 0.97, 0.9)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)


def test_gae_bootstraps_through_truncation_only():
    # one step, V(s) = 1, V(s') = 10, r = 0.5, gamma 0.9:
    # truncated -> 0.5 + 0.9 * 10 - 1 = 8.5; terminated -> 0.5 - 1 = -0.5
    one = jnp.ones((1, 2))
    adv, _ = losses.gae(
        0.5 * one, one, 10 * one, jnp.array([[False, True]]), jnp.array([[True, True]]), 0.9, 0.95
    )
    np.testing.assert_allclose(adv[0], [8.5, -0.5], rtol=1e-6)


def test_clipped_surrogate_by_hand():
    old = jnp.zeros(4)
    new = jnp.log(jnp.array([1.5, 0.5, 1.1, 0.7]))
    adv = jnp.array([1.0, 1.0, -2.0, -1.0])
    loss, stats = losses.clipped_surrogate(new, old, adv, 0.2)
    # min(rho A, clip(rho, 0.8, 1.2) A) = 1.2, 0.5, -2.2, -0.8; mean -0.325
    assert float(loss) == pytest.approx(0.325, rel=1e-6)
    assert float(stats["clip_fraction"]) == pytest.approx(0.75)  # 1.5, 0.5 and 0.7 are outside
    ratio = np.array([1.5, 0.5, 1.1, 0.7])
    assert float(stats["approx_kl"]) == pytest.approx(np.mean(ratio - 1 - np.log(ratio)), rel=1e-5)


def test_value_loss_by_hand():
    value, old, target = jnp.array([2.0, 0.0]), jnp.array([1.0, 0.0]), jnp.array([3.0, 0.5])
    assert float(losses.value_loss(value, old, target, None)) == pytest.approx(0.5 * (1 + 0.25) / 2)
    # clipped: V 2.0 is clipped to 1.2 -> (1.2 - 3)^2 = 3.24 > 1; second: 0.25 either way
    assert float(losses.value_loss(value, old, target, 0.2)) == pytest.approx(
        0.5 * (3.24 + 0.25) / 2
    )


def test_q_learning_target_and_td_loss_by_hand():
    reward = jnp.array([1.0, -1.0])
    next_q = jnp.array([[0.5, 2.0, -1.0], [3.0, 0.0, 1.0]])
    target = losses.q_learning_target(reward, jnp.array([False, True]), next_q, 0.9)
    np.testing.assert_allclose(target, [1.0 + 0.9 * 2.0, -1.0])
    assert float(losses.td_loss(jnp.array([2.0, 0.0]), target)) == pytest.approx(
        0.5 * ((2.0 - 2.8) ** 2 + 1.0) / 2
    )


def test_tanh_gaussian_entropy_is_unbiased():
    mean, log_std = jnp.array([[0.3, -1.0]]), jnp.array([[-0.5, 0.2]])
    keys = jax.random.split(jax.random.PRNGKey(0), 20_000)
    estimate = jax.vmap(lambda k: tanh_gaussian_entropy(mean, log_std, k))(keys).mean()
    u = mean + jnp.exp(log_std) * jax.random.normal(jax.random.PRNGKey(1), (20_000, 2))
    monte_carlo = -tanh_gaussian_log_prob(mean, log_std, u).mean()
    assert float(estimate) == pytest.approx(float(monte_carlo), abs=0.02)


def test_epsilon_schedule():
    hyper = DQNHyperparams(
        gamma=0.9, tau=0.1, eps_start=1.0, eps_end=0.1, eps_decay_steps=jnp.asarray(1000.0)
    )
    values = [float(epsilon(hyper, jnp.asarray(s))) for s in (0, 500, 1000, 5000)]
    np.testing.assert_allclose(values, [1.0, 0.55, 0.1, 0.1], rtol=1e-6)


def run(algo, iterations):
    state = jax.jit(algo.prefill)(jax.jit(algo.init)(jax.random.PRNGKey(0)))
    iterate = jax.jit(algo.train_iteration, donate_argnums=0)
    for _ in range(iterations):
        state, metrics = iterate(state)
    return state, metrics


PPO_PROBE = dict(num_envs=64, steps_per_iteration=8, num_minibatches=4, update_epochs=4,
                 hidden=(64, 64), learning_rate=1e-3, ent_coef=0.0)  # fmt: skip


def test_ppo_learns_bandit():
    ppo = make_ppo(PPOConfig(**PPO_PROBE), envs.AutoReset(ContinuousBandit(target=(0.5, -0.3))))
    state, metrics = run(ppo, 100)
    action = ppo.policy(state.policy_params, jnp.ones((1, 1)), None, deterministic=True)[0]
    np.testing.assert_allclose(np.asarray(action), [0.5, -0.3], atol=0.1)
    assert metrics["episode/return"] > 0.95
    assert all(bool(v) for k, v in metrics.items() if k.startswith("finite/"))


@pytest.mark.parametrize("activation, softplus_std", [("relu", False), ("swish", False),
                                                      ("relu", True)])  # fmt: skip
def test_ppo_learns_reach_1d(activation, softplus_std):
    cfg = PPOConfig(num_envs=32, steps_per_iteration=32, num_minibatches=4, update_epochs=4,
                    hidden=(64, 64), learning_rate=1e-3, gamma=0.9, activation=activation,
                    softplus_std=softplus_std)  # fmt: skip
    ppo = make_ppo(cfg, envs.AutoReset(Reach1D()))
    state, metrics = run(ppo, 40)
    obs = jnp.array([[0.0, 0.8], [-0.4, 1.2], [0.4, 0.4]])
    action = np.asarray(ppo.policy(state.policy_params, obs, None, deterministic=True))
    assert np.all(action[:, 0] > 0.8)
    assert metrics["episode/success"] == 1.0
    assert int(state.counters.env_steps) == 40 * 32 * 32
    assert int(state.counters.grad_steps) == 40 * 4 * 4


@pytest.mark.parametrize("softplus_std, std", [(False, 1.0), (True, 0.6941)])
def test_ppo_policy_standard_deviation(softplus_std, std):
    """With a zero log-std head the pre-tanh spread is exp(0) = 1, or softplus(0) + 0.001."""
    cfg = PPOConfig(**{**PPO_PROBE, "softplus_std": softplus_std})
    ppo = make_ppo(cfg, envs.AutoReset(ContinuousBandit(target=(0.5, -0.3))))
    params = jax.jit(ppo.init)(jax.random.PRNGKey(0)).policy_params
    head = params.actor["params"]["Dense_1"]
    zeroed = {"kernel": jnp.zeros_like(head["kernel"]), "bias": jnp.zeros_like(head["bias"])}
    params = params.replace(actor={"params": {**params.actor["params"], "Dense_1": zeroed}})
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    sample = jax.vmap(lambda k: ppo.policy(params, jnp.ones((1, 1)), k)[0])(keys)
    mean = ppo.policy(params, jnp.ones((1, 1)), None, deterministic=True)[0]
    pre_tanh = np.arctanh(np.clip(np.asarray(sample), -0.999999, 0.999999))
    np.testing.assert_allclose(pre_tanh.std(axis=0), std, rtol=0.05)
    np.testing.assert_allclose(pre_tanh.mean(axis=0), np.arctanh(np.asarray(mean)), atol=0.08)


@pytest.fixture(scope="module")
def ppo_one_update():
    """One iteration of a single-minibatch, single-epoch PPO from the same state, with the
    observation statistics merged after the update and before it."""
    cfg = dict(PPO_PROBE, num_minibatches=1, update_epochs=1)
    env = envs.AutoReset(Reach1D())
    out = {}
    for before in (False, True):
        ppo = make_ppo(PPOConfig(**cfg, stats_before_update=before), env)
        state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
        out[before] = (state, *jax.jit(ppo.train_iteration)(state))
    return out


def test_ppo_update_sees_the_rollouts_statistics_unless_stats_before_update(ppo_one_update):
    """After: the update's inputs are normalised as the rollout's were, so the ratio starts at
    1 (approx KL 0). Before: as the next rollout's will be, so it does not. The statistics
    kept for the next rollout are the same merge of the same rollout either way."""
    start, after, metrics_after = ppo_one_update[False]
    _, before, metrics_before = ppo_one_update[True]
    assert float(metrics_after["approx_kl"]) < 1e-6
    assert float(metrics_before["approx_kl"]) > 1e-3
    jax.tree.map(np.testing.assert_array_equal, after.obs_stats, before.obs_stats)
    assert float(after.obs_stats.count) == 64 * 8 > float(start.obs_stats.count) == 0


DQN_PROBE = dict(num_envs=16, batch_size=128, buffer_size=10_000, hidden=(64, 64),
                 steps_per_iteration=20, learning_starts=256, gamma=0.9, learning_rate=1e-3,
                 eps_decay_steps=3000, tau=0.05)  # fmt: skip


@pytest.mark.parametrize("double_q", [False, True])
def test_qlearning_learns_chain_values(double_q):
    dqn = make_dqn(DQNConfig(**DQN_PROBE, double_q=double_q), envs.AutoReset(DiscreteChain()))
    state, metrics = run(dqn, 30)
    q = QNetwork(hidden=(64, 64), num_actions=2).apply(
        state.q_params, normalize(state.obs_stats, jnp.eye(6)[:5])
    )
    # moving right from cell k reaches the goal (reward 1) after 5 - k steps: Q = 0.9^(4 - k)
    np.testing.assert_allclose(np.asarray(q[:, 1]), 0.9 ** np.arange(4, -1, -1), atol=0.05)
    assert np.all(np.asarray(q[:, 1] > q[:, 0]))
    # the policy returns the continuous action of the greedy index
    action = dqn.policy(state.policy_params, jnp.eye(6)[:2], None, deterministic=True)
    np.testing.assert_allclose(np.asarray(action), [[1.0, 0.0], [1.0, 0.0]])
    assert metrics["episode/success"] == 1.0
    assert float(metrics["epsilon"]) == pytest.approx(0.05)


@pytest.mark.parametrize("which", ["ppo", "qlearning"])
def test_train_iteration_traced_once(which):
    if which == "ppo":
        algo = make_ppo(PPOConfig(**{**PPO_PROBE, "hidden": (8,)}), envs.AutoReset(Reach1D()))
    else:
        algo = make_dqn(DQNConfig(**{**DQN_PROBE, "hidden": (8,)}), envs.AutoReset(DiscreteChain()))
    traces = []

    def counted(state):
        traces.append(1)
        return algo.train_iteration(state)

    iterate = jax.jit(counted, donate_argnums=0)
    state = jax.jit(algo.prefill)(jax.jit(algo.init)(jax.random.PRNGKey(0)))
    for _ in range(3):
        state, _ = iterate(state)
    assert len(traces) == 1 and int(state.counters.iteration) == 3


@pytest.mark.parametrize(
    "cls, overrides, message",
    [
        (PPOConfig, {"num_minibatches": 3}, "is not divisible by num_minibatches=3"),
        (PPOConfig, {"clip_eps": 0.0}, "clip_eps must be > 0"),
        (PPOConfig, {"gae_lambda": 1.5}, "gae_lambda must be in"),
        (PPOConfig, {"ent_coef": -0.1}, "ent_coef must be non-negative"),
        (PPOConfig, {"activation": "gelu"}, "unknown activation 'gelu'; choose one of relu"),
        (DQNConfig, {"activation": "Swish"}, "unknown activation 'Swish'"),
        (DQNConfig, {"eps_end": 2.0}, "eps_end must be in"),
        (DQNConfig, {"learning_rate": 0.0}, "learning_rate must be > 0"),
        (DQNConfig, {"batch_size": 20_000}, "batch_size=20000 is larger than buffer_size=10000"),
    ],
)
def test_bad_config(cls, overrides, message):
    base = PPO_PROBE if cls is PPOConfig else DQN_PROBE
    with pytest.raises(ValueError, match=message):
        cls(**{**base, **overrides}).validate()


@pytest.mark.parametrize("activation", ["relu", "swish", "tanh", "elu"])
def test_networks_use_the_named_activation(activation):
    net = ValueNetwork(hidden=(5, 3), activation=activation)
    obs = jax.random.normal(jax.random.PRNGKey(1), (4, 2))
    params = net.init(jax.random.PRNGKey(0), obs)["params"]
    act = {"relu": jax.nn.relu, "swish": jax.nn.silu, "tanh": jnp.tanh, "elu": jax.nn.elu}
    x = obs
    for i in range(3):
        layer = params["MLP_0"][f"Dense_{i}"]
        x = x @ layer["kernel"] + layer["bias"]
        x = act[activation](x) if i < 2 else x[..., 0]
    np.testing.assert_allclose(net.apply({"params": params}, obs), x, rtol=1e-5, atol=1e-6)


def test_swish_presets_and_older_runs_stay_relu():
    """0.7 trains PPO (cpu, gpu) and the SAC family (cpu) with swish; a config saved before the
    field existed has no activation and must rebuild the ReLU network it was trained with."""
    swish = {("cpu", "ppo"), ("gpu", "ppo"), ("cpu", "sac"), ("cpu", "improved_sac")}
    for preset in ("smoke", "cpu", "paper", "gpu"):
        for algo in ("ppo", "sac", "improved_sac", "qlearning"):
            expected = "swish" if (preset, algo) in swish else "relu"
            assert algorithm_config(algo, preset_values(preset, algo)).activation == expected
    for algo in ("ppo", "improved_sac"):
        saved = {k: v for k, v in preset_values("cpu", algo).items() if k != "activation"}
        assert algorithm_config(algo, saved).activation == "relu"
