"""SAC and improved SAC (adaptive learning rate), massively vectorised.

`make_sac(config, env)` returns pure functions:
- `init(key) -> SACState` (networks, optimisers, an empty buffer, reset envs);
- `prefill(state) -> state` (random actions until `learning_starts` transitions are stored);
- `train_iteration(state) -> (state, metrics)`: `steps_per_iteration` times, step all
  `num_envs` envs once with the current policy, store the transitions, and take
  `grad_updates_per_step` gradient steps; then update the adaptive learning rate.
- `policy(params, obs, key, deterministic) -> action`, the contract shared with evaluation.
The caller jits them (donating the state) and decides how to loop, log and checkpoint.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from adasac_jax import config_checks, losses
from adasac_jax.adaptive_lr import (
    LR_MODES,
    AdaptiveLRConfig,
    AdaptiveLRState,
    adaptive_lr_init,
    adaptive_lr_observe,
)
from adasac_jax.agent import Algorithm, PolicyParams, check_rates, like, with_learning_rate
from adasac_jax.buffer import BufferState, Transition, buffer_init, buffer_rows, buffer_sample
from adasac_jax.gradients import gradient_step
from adasac_jax.networks import GaussianActor, TwinCritic, tanh_gaussian_sample
from adasac_jax.normalizer import RunningStats, normalize, stats_init
from adasac_jax.offpolicy import example_transition, make_collector, make_prefill, run_updates
from adasac_jax.parallel import ONE_DEVICE, Shards
from adasac_jax.rollout import Counters, all_finite, counters_init, summarise_steps


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Static configuration: shapes, counts and switches (changing one recompiles)."""

    num_envs: int = 64
    batch_size: int = 256
    buffer_size: int = 100_000
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    """Hidden-layer activation of every network (networks.ACTIVATIONS)."""
    grad_updates_per_step: int = 4
    steps_per_iteration: int = 50
    learning_starts: int = 5_000
    learn_alpha: bool = True
    adaptive_lr: bool = False
    adaptive_lr_config: AdaptiveLRConfig = AdaptiveLRConfig()
    lr_mode: str = "paper"
    """Reading of the loss-ratio rate: "paper" (eta_0 * ratio) or "compounding"
    (eta_{t-1} * ratio); see adasac_jax/adaptive_lr.py."""
    lr_window: int = 0
    """Gradient updates per loss ratio (a multiple of grad_updates_per_step); 0 takes one
    training iteration's updates (steps_per_iteration * grad_updates_per_step)."""
    normalize_obs: bool = True
    # Initial values of the traced hyperparameters (SACHyperparams).
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 0.2
    target_entropy: float | None = None
    """Defaults to -action_size."""

    def validate(self) -> SACConfig:
        config_checks.positive(self, "num_envs", "batch_size", "buffer_size",
                               "grad_updates_per_step", "steps_per_iteration")  # fmt: skip
        config_checks.network(self)
        config_checks.greater_than_zero(self, "actor_lr", "critic_lr", "alpha_lr", "init_alpha",
                                        "tau")  # fmt: skip
        config_checks.in_unit_interval(self, "gamma")
        config_checks.replay(self)
        if self.lr_mode not in LR_MODES:
            raise ValueError(f"lr_mode must be one of {', '.join(LR_MODES)}, got {self.lr_mode!r}")
        if self.lr_window < 0 or self.lr_window % self.grad_updates_per_step:
            raise ValueError(
                f"lr_window must be 0 or a positive multiple of grad_updates_per_step "
                f"({self.grad_updates_per_step}), got {self.lr_window}"
            )
        return self

    @property
    def lr_window_updates(self) -> int:
        """Gradient updates per loss ratio."""
        return self.lr_window or self.steps_per_iteration * self.grad_updates_per_step


@struct.dataclass
class SACHyperparams:
    """Traced hyperparameters: a sweep over them is a vmap, not a recompile."""

    actor_lr: jax.Array
    """Base policy learning rate eta_0 (the adaptive multiplier scales it)."""
    gamma: jax.Array
    tau: jax.Array
    target_entropy: jax.Array


@struct.dataclass
class SACState:
    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    log_alpha: jax.Array
    actor_opt_state: Any
    critic_opt_state: Any
    alpha_opt_state: Any
    lr: AdaptiveLRState
    obs_stats: RunningStats
    buffer: BufferState
    env_state: Any
    key: jax.Array
    hyper: SACHyperparams
    counters: Counters

    @property
    def policy_params(self) -> PolicyParams:
        return PolicyParams(actor=self.actor_params, obs_stats=self.obs_stats)


def make_sac(config: SACConfig, env, shards: Shards = ONE_DEVICE) -> Algorithm:
    """Builds SAC for `env` (an auto-resetting env with brax's interface); with
    `shards.count > 1` the functions are one device's part of a data-parallel program
    (adasac_jax/parallel.py): num_envs, batch_size and buffer_size count every device's."""
    cfg = config.validate()
    local_envs = shards.local(cfg.num_envs, "num_envs")
    shards.local(cfg.batch_size, "batch_size")
    buffer_capacity = buffer_rows(cfg.buffer_size, cfg.num_envs) * local_envs
    action_size = env.action_size
    obs_size = env.observation_size
    actor = GaussianActor(hidden=cfg.hidden, action_size=action_size, activation=cfg.activation)
    critic = TwinCritic(hidden=cfg.hidden, activation=cfg.activation)
    actor_opt = optax.inject_hyperparams(optax.adam)(learning_rate=cfg.actor_lr)
    critic_opt = optax.inject_hyperparams(optax.adam)(learning_rate=cfg.critic_lr)
    alpha_opt = optax.inject_hyperparams(optax.adam)(learning_rate=cfg.alpha_lr)
    target_entropy = -float(action_size) if cfg.target_entropy is None else cfg.target_entropy
    reset_batch = jax.vmap(env.reset)
    lr_cfg = cfg.adaptive_lr_config.replace(mode=cfg.lr_mode)

    def observe(stats, obs):
        return normalize(stats if cfg.normalize_obs else None, obs)

    def policy(params: PolicyParams, obs, key, deterministic: bool = False):
        mean, log_std = actor.apply(params.actor, observe(params.obs_stats, obs))
        if deterministic:
            return jnp.tanh(mean)
        return tanh_gaussian_sample(mean, log_std, key)[0]

    def act(params: PolicyParams, obs, key):
        """Training's exploration: the policy with one key per env (see parallel.py)."""
        return jax.vmap(policy, in_axes=(None, 0, 0))(params, obs, shards.row_keys(key, local_envs))

    def sample(mean, log_std, key):
        """tanh-Gaussian samples of a batch, one key per batch row."""
        keys = shards.row_keys(key, mean.shape[0])
        return jax.vmap(tanh_gaussian_sample)(mean, log_std, keys)

    def init(key) -> SACState:
        k_actor, k_critic, k_env, key = jax.random.split(key, 4)
        dummy_obs = jnp.zeros((1, obs_size))
        dummy_action = jnp.zeros((1, action_size))
        actor_params = actor.init(k_actor, dummy_obs)
        critic_params = critic.init(k_critic, dummy_obs, dummy_action)
        log_alpha = jnp.log(jnp.asarray(cfg.init_alpha, jnp.float32))
        example = example_transition(obs_size, (action_size,))
        return SACState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=critic_params,
            log_alpha=log_alpha,
            actor_opt_state=actor_opt.init(actor_params),
            critic_opt_state=critic_opt.init(critic_params),
            alpha_opt_state=alpha_opt.init(log_alpha),
            lr=adaptive_lr_init(),
            obs_stats=stats_init(obs_size),
            buffer=buffer_init(buffer_capacity, local_envs, example),
            env_state=reset_batch(shards.row_keys(k_env, local_envs)),
            key=key,
            hyper=SACHyperparams(
                actor_lr=jnp.asarray(cfg.actor_lr, jnp.float32),
                gamma=jnp.asarray(cfg.gamma, jnp.float32),
                tau=jnp.asarray(cfg.tau, jnp.float32),
                target_entropy=jnp.asarray(target_entropy, jnp.float32),
            ),
            counters=counters_init(),
        )

    collect = make_collector(env, cfg.num_envs, cfg.normalize_obs, shards)

    def random_action(key):
        uniform = functools.partial(jax.random.uniform, shape=(action_size,), minval=-1, maxval=1)
        action = jax.vmap(uniform)(shards.row_keys(key, local_envs))
        return action, action

    prefill = make_prefill(collect, cfg.num_envs, cfg.learning_starts, random_action)

    def critic_loss_fn(critic_params, state: SACState, batch: Transition, key):
        alpha = jnp.exp(state.log_alpha)
        obs = observe(state.obs_stats, batch.obs)
        next_obs = observe(state.obs_stats, batch.next_obs)
        mean, log_std = actor.apply(state.actor_params, next_obs)
        next_action, next_log_prob = sample(mean, log_std, key)
        next_q = critic.apply(state.target_critic_params, next_obs, next_action).min(0)
        target = losses.soft_td_target(
            batch.reward, batch.terminated, next_q, next_log_prob, state.hyper.gamma, alpha
        )
        q = critic.apply(critic_params, obs, batch.action)
        return losses.critic_loss(q, target), {"q": q.mean(), "target": target.mean()}

    def actor_loss_fn(actor_params, state: SACState, obs, key):
        alpha = jnp.exp(state.log_alpha)
        mean, log_std = actor.apply(actor_params, obs)
        action, log_prob = sample(mean, log_std, key)
        q = critic.apply(state.critic_params, obs, action).min(0)
        return losses.actor_loss(q, log_prob, alpha), log_prob

    def alpha_loss_fn(log_alpha, log_prob, target_entropy):
        return losses.temperature_loss(log_alpha, log_prob, target_entropy), None

    def sample_batch(buffer, keys) -> Transition:
        return buffer_sample(buffer, keys[0], cfg.batch_size, shards)

    def update(state: SACState, keys_batch) -> tuple[SACState, dict]:
        (_, k_critic, k_actor), batch = keys_batch  # batch = sample_batch(state.buffer, keys)
        c_loss, c_aux, critic_params, critic_opt_state = gradient_step(
            critic_loss_fn, state.critic_params, state.critic_opt_state, critic_opt,
            state, batch, k_critic, shards=shards,
        )  # fmt: skip
        state = state.replace(critic_params=critic_params, critic_opt_state=critic_opt_state)
        obs = observe(state.obs_stats, batch.obs)
        a_loss, log_prob, actor_params, actor_opt_state = gradient_step(
            actor_loss_fn, state.actor_params, state.actor_opt_state, actor_opt, state, obs,
            k_actor, shards=shards,
        )  # fmt: skip
        log_alpha, alpha_opt_state = state.log_alpha, state.alpha_opt_state
        if cfg.learn_alpha:
            _, _, log_alpha, alpha_opt_state = gradient_step(
                alpha_loss_fn, log_alpha, alpha_opt_state, alpha_opt, log_prob,
                state.hyper.target_entropy, shards=shards,
            )  # fmt: skip
        state = state.replace(
            actor_params=actor_params,
            actor_opt_state=actor_opt_state,
            log_alpha=log_alpha,
            alpha_opt_state=alpha_opt_state,
            target_critic_params=losses.polyak(
                state.target_critic_params, critic_params, state.hyper.tau
            ),
        )
        metrics = {
            "loss/critic": c_loss,
            "loss/actor": a_loss,
            "alpha": jnp.exp(log_alpha),
            "entropy": -log_prob.mean(),
            "q_mean": c_aux["q"],
        }
        return state, metrics

    def train_step(state: SACState, _) -> tuple[SACState, tuple[dict, dict]]:
        key, k_act, k_update = jax.random.split(state.key, 3)
        action = act(state.policy_params, state.env_state.obs, k_act)
        state, step_stats = collect(state.replace(key=key), action, action)
        # per update: the keys of its batch, its critic step and its actor step
        keys = jax.vmap(jax.random.split, in_axes=(0, None))(
            jax.random.split(k_update, cfg.grad_updates_per_step), 3
        )
        state, update_metrics = run_updates(update, sample_batch, state, keys)
        if cfg.adaptive_lr:
            losses_now = shards.mean(update_metrics["loss/actor"])  # the same on every device
            lr = adaptive_lr_observe(lr_cfg, state.lr, losses_now, cfg.lr_window_updates)
            opt_state = state.actor_opt_state
            hyperparams = {
                **opt_state.hyperparams,
                "learning_rate": state.hyper.actor_lr * lr.multiplier,
            }
            opt_state = opt_state._replace(hyperparams=hyperparams)
            state = state.replace(lr=lr, actor_opt_state=opt_state)
        return state, (step_stats, update_metrics)

    def train_iteration(state: SACState) -> tuple[SACState, dict]:
        state, (step_stats, update_metrics) = jax.lax.scan(
            train_step, state, None, length=cfg.steps_per_iteration
        )
        metrics = shards.mean({k: v.mean() for k, v in update_metrics.items()})
        metrics.update(summarise_steps(step_stats, shards))
        counters = state.counters.replace(
            iteration=state.counters.iteration + 1,
            grad_steps=state.counters.grad_steps
            + cfg.steps_per_iteration * cfg.grad_updates_per_step,
        )
        state = state.replace(counters=counters)
        lr = state.lr
        metrics.update(
            {
                "lr_multiplier": lr.multiplier,
                "lr/ratios": lr.ratios,
                "lr/clipped": lr.clipped,
                "lr/forced": lr.forced,
                "actor_lr": state.actor_opt_state.hyperparams["learning_rate"],
                "env_steps": counters.env_steps,
                "episodes": counters.episodes,
                "grad_steps": counters.grad_steps,
                "iteration": counters.iteration,
            }
        )
        finite = {
            "actor parameters": all_finite(state.actor_params),
            "critic parameters": all_finite(state.critic_params),
            "critic loss": jnp.isfinite(metrics["loss/critic"]),
            "actor loss": jnp.isfinite(metrics["loss/actor"]),
            "temperature": jnp.isfinite(state.log_alpha),
        }
        metrics.update({f"finite/{k}": v for k, v in finite.items()})
        return state, metrics

    def set_learning_rates(state: SACState, rates: dict) -> SACState:
        """actor_lr is the base rate eta_0: the actor's step size becomes the new eta_0 times
        the adaptive multiplier in use (1 without the adaptive rate)."""
        check_rates(rates, LEARNING_RATES)
        if "actor_lr" in rates:
            eta_0 = like(state.hyper.actor_lr, rates["actor_lr"])
            state = state.replace(
                hyper=state.hyper.replace(actor_lr=eta_0),
                actor_opt_state=with_learning_rate(
                    state.actor_opt_state, eta_0 * state.lr.multiplier
                ),
            )
        if "critic_lr" in rates:
            critic = with_learning_rate(state.critic_opt_state, rates["critic_lr"])
            state = state.replace(critic_opt_state=critic)
        if "alpha_lr" in rates:
            state = state.replace(
                alpha_opt_state=with_learning_rate(state.alpha_opt_state, rates["alpha_lr"])
            )
        return state

    return Algorithm(
        config=cfg,
        init=init,
        prefill=prefill,
        train_iteration=train_iteration,
        policy=policy,
        set_learning_rates=set_learning_rates,
        learning_rates=LEARNING_RATES,
    )


LEARNING_RATES = ("actor_lr", "critic_lr", "alpha_lr")
"""SACConfig's learning rates."""
