"""The harness that runs Brax's own trainers on our env (benchmarks/brax_reference.py)."""

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_wrappers

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "benchmarks"))
import brax_reference  # noqa: E402

from adasac_jax.algorithms import preset_values  # noqa: E402


def test_episodes_restart_whole_under_brax_auto_reset():
    """Brax's training wrappers (episode counter, auto-reset to the first state) around our
    env: episodes of a standing robot end at the time limit and only there, and our env's own
    step counter restarts with them. Without RestartsInfo that counter runs on, so every step
    after the first episode ends one."""
    length, batch, steps = 4, 2, 11
    env = brax_reference.brax_env("empty", episode_length=length)
    wrapped = brax_wrappers.wrap(env, episode_length=length)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    step = jax.jit(wrapped.step)
    dones, counters = [], []
    for _ in range(steps):
        state = step(state, jnp.zeros((batch, 2)))
        dones.append(np.asarray(state.done))
        counters.append(np.asarray(state.info["step"]))
    dones = np.stack(dones)
    ended = (np.arange(1, steps + 1) % length == 0)[:, None]
    np.testing.assert_array_equal(dones, np.broadcast_to(ended, dones.shape).astype(np.float32))
    np.testing.assert_array_equal(np.stack(counters)[-1], (steps % length) * np.ones(batch))


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_brax_trainers_are_evaluated_deterministically(algo):
    """Time to success is defined on a deterministic evaluation. Brax's SAC samples its
    evaluation actions unless asked not to, which at its initial temperature of 1 is close to
    random: the first GPU run of its time to success was measured so."""
    values = preset_values("gpu", algo)
    kwargs = getattr(brax_reference, f"{algo}_kwargs")(values, brax_reference.brax_env("empty"))
    assert kwargs["deterministic_eval"] is True
    assert kwargs["num_envs"] == values["num_envs"]


@pytest.mark.parametrize("algo", ["sac", "ppo"])
@pytest.mark.parametrize("activation", ["relu", "swish"])
def test_brax_trainers_get_our_network(algo, activation):
    """The same network on both sides: Brax's PPO networks default to swish, its SAC's to
    ReLU; each is given ours."""
    values = {**preset_values("gpu", algo), "activation": activation, "hidden": (64, 32)}
    env = brax_reference.brax_env("empty")
    kwargs = getattr(brax_reference, f"{algo}_kwargs")(values, env)
    networks = kwargs["network_factory"](env.observation_size, env.action_size)
    params = networks.policy_network.init(jax.random.PRNGKey(0))
    obs = jnp.ones((1, env.observation_size))
    ours = jax.nn.relu if activation == "relu" else jax.nn.swish
    kernels = [params["params"][f"hidden_{i}"]["kernel"] for i in range(3)]
    biases = [params["params"][f"hidden_{i}"]["bias"] for i in range(3)]
    x = obs
    for i, (w, b) in enumerate(zip(kernels, biases, strict=True)):
        x = x @ w + b
        if i < 2:
            x = ours(x)
    np.testing.assert_allclose(networks.policy_network.apply(None, params, obs), x, rtol=1e-5)
