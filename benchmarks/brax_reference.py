"""What the benchmarks need to run Brax's own trainers on our NavEnv (not part of the library).

- Brax 0.14 calls `jax.device_put_replicated`, which current JAX removed:
  `restore_device_put_replicated` puts it back as `jax.device_put` of the value stacked once
  per device (what the old function returned), only when JAX lacks it.
- Brax's trainers keep `done` as float32 while ours is bool: `FloatDone` casts at the boundary.
- Brax's auto-reset returns a finished env to its cached first pipeline_state and obs but
  leaves `info` as the episode left it: `RestartsInfo` restarts our env's own episode fields
  with them (before 2026-12-15 it did not, and our step counter, never reset, ended every step
  after an env's 300th: Brax's trainers then learned from one-step episodes).
- `sac_kwargs` / `ppo_kwargs` translate our preset fields into the trainers' arguments, so
  that both sides train with the same envs, batch, updates per step and network, and are
  evaluated deterministically as ours are (Brax's SAC samples its evaluation actions by
  default; before 2026-12-15's third session its time to success was measured so). What has
  no argument stays Brax's: SAC's temperature starts at 1 (ours at `init_alpha`, 0.2). The
  hidden activation is ours too (`activation`): Brax's PPO networks default to swish, and
  before 0.7 its PPO ran with swish against our ReLU.
- `make_sac_step` rebuilds Brax's SAC training step from its pieces, so that
  benchmarks/train_step_profile.py can time its experience collection and its updates apart.
Brax's own wrappers (episode counter, auto-reset to the cached first state of each env)
replace our AutoReset inside its trainers.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from envs import startup

startup.import_mjx_quietly()  # before brax imports mujoco.mjx

from brax import envs as brax_envs  # noqa: E402
from brax.envs import base as brax_base  # noqa: E402
from brax.training import acting  # noqa: E402

import envs  # noqa: E402
from adasac_jax.networks import ACTIVATIONS  # noqa: E402


def restore_device_put_replicated() -> None:
    if hasattr(jax, "device_put_replicated"):
        return

    def device_put_replicated(x, devices):
        stacked = jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
        return jax.device_put(stacked, devices[0]) if len(devices) == 1 else stacked

    jax.device_put_replicated = device_put_replicated


class FloatDone(brax_base.Wrapper):
    """Brax's trainers keep `done` as float32 (ours is bool); cast it at the boundary."""

    def reset(self, rng):
        state = self.env.reset(rng)
        return state.replace(done=state.done.astype(jnp.float32))

    def step(self, state, action):
        nxt = self.env.step(state.replace(done=state.done > 0), action)
        return nxt.replace(done=nxt.done.astype(jnp.float32))


class RestartsInfo(brax_base.Wrapper):
    """When an episode ends, resets our env's own `info` fields (its step counter, goal, the
    movers' velocities, previous action and goal distance, path length) to the first state's,
    as Brax's AutoResetWrapper does with pipeline_state and obs. The noise key runs on."""

    def reset(self, rng):
        state = self.env.reset(rng)
        first = {k: v for k, v in state.info.items() if k != "rng"}
        return state.replace(info={**state.info, "first_info": first})

    def step(self, state, action):
        nxt = self.env.step(state, action)
        first = nxt.info["first_info"]
        restarted = {k: jnp.where(nxt.done, v, nxt.info[k]) for k, v in first.items()}
        return nxt.replace(info={**nxt.info, **restarted})


def brax_env(scene: str, **overrides) -> FloatDone:
    """Our NavEnv as Brax's trainers take it (they add their own episode and auto-reset
    wrappers)."""
    return FloatDone(RestartsInfo(envs.make(scene, **overrides)))


class _Recording(dict):
    """A dict that remembers which keys were read."""

    def __init__(self, values):
        super().__init__(values)
        self.read = set()

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)


def fields_taken(which: str, cfg: dict, env) -> set:
    """The preset fields that `sac_kwargs` or `ppo_kwargs` pass on to Brax's trainer; any other
    value set for a comparison would change our run and not Brax's."""
    recording = _Recording(cfg)
    TRAINER_KWARGS[which](recording, env)
    return recording.read


def sac_kwargs(cfg: dict, env) -> dict:
    """brax.training.agents.sac.train arguments from our SAC preset fields."""
    from brax.training.agents.sac import networks as sac_networks

    return dict(
        episode_length=env.cfg.episode_length,
        num_envs=cfg["num_envs"],
        learning_rate=cfg["critic_lr"],
        discounting=cfg["gamma"],
        batch_size=cfg["batch_size"],
        normalize_observations=True,
        tau=cfg["tau"],
        min_replay_size=cfg["learning_starts"],
        max_replay_size=cfg["buffer_size"],
        grad_updates_per_step=cfg["grad_updates_per_step"],
        deterministic_eval=True,  # Brax's SAC samples its evaluation actions unless told
        network_factory=functools.partial(
            sac_networks.make_sac_networks,
            hidden_layer_sizes=tuple(cfg["hidden"]),
            activation=ACTIVATIONS[cfg["activation"]],
        ),
    )


def ppo_kwargs(cfg: dict, env) -> dict:
    """brax.training.agents.ppo.train arguments from our PPO preset fields: the same rollout
    (num_envs x steps_per_iteration), minibatches and epochs, losses and network."""
    from brax.training.agents.ppo import networks as ppo_networks

    hidden = tuple(cfg["hidden"])
    return dict(
        episode_length=env.cfg.episode_length,
        num_envs=cfg["num_envs"],
        unroll_length=cfg["steps_per_iteration"],
        num_minibatches=cfg["num_minibatches"],
        batch_size=cfg["num_envs"] // cfg["num_minibatches"],
        num_updates_per_batch=cfg["update_epochs"],
        learning_rate=cfg["learning_rate"],
        entropy_cost=cfg["ent_coef"],
        discounting=cfg["gamma"],
        gae_lambda=cfg["gae_lambda"],
        clipping_epsilon=cfg["clip_eps"],
        vf_loss_coefficient=cfg["vf_coef"],
        max_grad_norm=cfg["max_grad_norm"],
        normalize_observations=True,
        deterministic_eval=True,
        network_factory=functools.partial(
            ppo_networks.make_ppo_networks,
            policy_hidden_layer_sizes=hidden,
            value_hidden_layer_sizes=hidden,
            activation=ACTIVATIONS[cfg["activation"]],  # Brax's PPO would use swish
        ),
    )


TRAINER_KWARGS = {"sac": sac_kwargs, "ppo": ppo_kwargs}
"""Brax's trainer (`brax.training.agents.<name>.train`) -> its arguments from our preset."""


@struct.dataclass
class SACStepState:
    """What Brax's SAC training step carries: its TrainingState, the envs and the replay."""

    training: Any
    env_state: Any
    buffer: Any


def make_sac_step(cfg: dict, scene: str, **scene_fields):
    """Brax's SAC training step on our env, rebuilt from Brax's public pieces the way
    brax.training.agents.sac.train composes them (its step is a closure there), so that a
    profile can time its parts: `experience` (the policy, the env step with Brax's training
    wrappers, the observation statistics, the replay insert) and `updates` (one sample of
    batch_size x grad_updates_per_step transitions, then a scan of that many SGD steps:
    temperature, critic, actor, Polyak). Returns (init(key) -> SACStepState, experience,
    updates), the last two `(state, key) -> state`; init steps the envs once into the
    replay, so that it can be sampled."""
    from brax.training import gradients, replay_buffers, types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.sac import losses as sac_losses
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac.train import TrainingState

    env = brax_env(scene, **scene_fields)
    wrapped = brax_envs.training.wrap(env, episode_length=env.cfg.episode_length)
    kwargs = sac_kwargs(cfg, env)
    obs_size, action_size = env.observation_size, env.action_size
    network = kwargs["network_factory"](
        observation_size=obs_size, action_size=action_size,
        preprocess_observations_fn=running_statistics.normalize,
    )  # fmt: skip
    make_policy = sac_networks.make_inference_fn(network)
    alpha_opt, policy_opt, q_opt = (optax.adam(3e-4), optax.adam(kwargs["learning_rate"]),
                                    optax.adam(kwargs["learning_rate"]))  # fmt: skip
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        network, reward_scaling=1.0, discounting=kwargs["discounting"], action_size=action_size
    )
    alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_opt, pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss, q_opt, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss, policy_opt, pmap_axis_name=None)
    updates_per_step, tau = kwargs["grad_updates_per_step"], kwargs["tau"]
    dummy = types.Transition(
        observation=jnp.zeros(obs_size), action=jnp.zeros(action_size), reward=0.0,
        discount=0.0, next_observation=jnp.zeros(obs_size),
        extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}},
    )  # fmt: skip
    replay = replay_buffers.UniformSamplingQueue(
        max_replay_size=kwargs["max_replay_size"], dummy_data_sample=dummy,
        sample_batch_size=kwargs["batch_size"] * updates_per_step,
    )  # fmt: skip

    def sgd_step(carry, transitions):
        training, key = carry
        key, k_alpha, k_critic, k_actor = jax.random.split(key, 4)
        t = training
        _, alpha_params, alpha_state = alpha_update(
            t.alpha_params, t.policy_params, t.normalizer_params, transitions, k_alpha,
            optimizer_state=t.alpha_optimizer_state,
        )  # fmt: skip
        alpha = jnp.exp(t.alpha_params)
        _, q_params, q_state = critic_update(
            t.q_params, t.policy_params, t.normalizer_params, t.target_q_params, alpha,
            transitions, k_critic, optimizer_state=t.q_optimizer_state,
        )  # fmt: skip
        _, policy_params, policy_state = actor_update(
            t.policy_params, t.normalizer_params, t.q_params, alpha, transitions, k_actor,
            optimizer_state=t.policy_optimizer_state,
        )  # fmt: skip
        target = jax.tree.map(lambda x, y: x * (1 - tau) + y * tau, t.target_q_params, q_params)
        training = t.replace(
            policy_optimizer_state=policy_state, policy_params=policy_params,
            q_optimizer_state=q_state, q_params=q_params, target_q_params=target,
            alpha_optimizer_state=alpha_state, alpha_params=alpha_params,
        )  # fmt: skip
        return (training, key), None

    def experience(state: SACStepState, key) -> SACStepState:
        t = state.training
        policy = make_policy((t.normalizer_params, t.policy_params))
        env_state, transitions = acting.actor_step(
            wrapped, state.env_state, policy, key, extra_fields=("truncation",)
        )
        normalizer = running_statistics.update(t.normalizer_params, transitions.observation)
        return state.replace(
            training=t.replace(normalizer_params=normalizer),
            env_state=env_state,
            buffer=replay.insert(state.buffer, transitions),
        )

    def updates(state: SACStepState, key) -> SACStepState:
        buffer, transitions = replay.sample(state.buffer)
        transitions = jax.tree.map(
            lambda x: jnp.reshape(x, (updates_per_step, -1) + x.shape[1:]), transitions
        )
        (training, _), _ = jax.lax.scan(sgd_step, (state.training, key), transitions)
        return state.replace(training=training, buffer=buffer)

    def init(key) -> SACStepState:
        k_policy, k_q, k_env, k_buffer, k_fill = jax.random.split(key, 5)
        log_alpha = jnp.asarray(0.0, jnp.float32)
        policy_params = network.policy_network.init(k_policy)
        q_params = network.q_network.init(k_q)
        training = TrainingState(
            policy_optimizer_state=policy_opt.init(policy_params), policy_params=policy_params,
            q_optimizer_state=q_opt.init(q_params), q_params=q_params, target_q_params=q_params,
            gradient_steps=types.UInt64(hi=0, lo=0), env_steps=types.UInt64(hi=0, lo=0),
            alpha_optimizer_state=alpha_opt.init(log_alpha), alpha_params=log_alpha,
            normalizer_params=running_statistics.init_state(
                specs.Array((obs_size,), jnp.dtype("float32"))
            ),
        )  # fmt: skip
        env_state = wrapped.reset(jax.random.split(k_env, kwargs["num_envs"]))
        state = SACStepState(training=training, env_state=env_state, buffer=replay.init(k_buffer))
        return experience(state, k_fill)

    return init, experience, updates
