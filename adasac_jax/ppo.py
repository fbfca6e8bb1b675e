"""PPO with GAE, massively vectorised (the paper's PPO baseline).

`make_ppo(config, env)` returns an `Algorithm`. Each iteration rolls out `steps_per_iteration`
steps of all `num_envs` envs, computes GAE(lambda) advantages with a reverse scan
(bootstrapping through truncation from the terminal observation's value), then runs
`update_epochs` epochs of `num_minibatches` minibatch steps on the clipped surrogate, the
(optionally clipped) value loss and an entropy bonus.

The policy is the same tanh-squashed Gaussian as SAC's actor (same network, same torso): its
log-probability is exact for the action the env executes, because the rollout stores the
pre-squash sample u and the Jacobian term of tanh cancels in the ratio. A clipped Gaussian
would instead put the probability mass of every out-of-range sample on the bounds, so the
log-probability would not be that of the executed action.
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
from adasac_jax.agent import Algorithm, PolicyParams, set_clipped_adam_rate
from adasac_jax.networks import (
    GaussianActor,
    ValueNetwork,
    tanh_gaussian_entropy,
    tanh_gaussian_log_prob,
)
from adasac_jax.normalizer import RunningStats, normalize, stats_init, stats_update
from adasac_jax.parallel import ONE_DEVICE, Shards, keys_for
from adasac_jax.rollout import Counters, all_finite, counters_init, step_statistics, summarise_steps
from envs.wrappers import batch_step


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static configuration: shapes, counts and switches (changing one recompiles)."""

    num_envs: int = 64
    steps_per_iteration: int = 64
    """Rollout length per env between updates."""
    num_minibatches: int = 8
    update_epochs: int = 4
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    """Hidden-layer activation of every network (networks.ACTIVATIONS)."""
    normalize_obs: bool = True
    normalize_advantages: bool = True
    clip_value: bool = True
    softplus_std: bool = False
    """Standard deviation softplus(head) + 0.001, as Brax's PPO (about 0.69 at the start);
    off: exp(head), as SAC's actor (about 1). The head is clipped to [-5, 2] either way."""
    stats_before_update: bool = False
    """Merge the rollout into the observation statistics before the update, as Brax's PPO, so
    the update trains on the inputs the next rollout sees; off: after it, so the update sees
    the rollout's own statistics (its first minibatch's probability ratio is 1)."""
    max_grad_norm: float = 0.5
    # Initial values of the traced hyperparameters (PPOHyperparams).
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01

    def validate(self) -> PPOConfig:
        config_checks.positive(self, "num_envs", "steps_per_iteration", "num_minibatches",
                               "update_epochs")  # fmt: skip
        config_checks.network(self)
        config_checks.greater_than_zero(self, "learning_rate", "clip_eps", "max_grad_norm")
        config_checks.in_unit_interval(self, "gamma", "gae_lambda")
        config_checks.non_negative(self, "vf_coef", "ent_coef")
        self.local_batch()
        return self

    def local_batch(self, shards: Shards = ONE_DEVICE) -> int:
        """Samples per device and rollout; an error unless minibatches split it evenly."""
        local_envs = shards.local(self.num_envs, "num_envs")
        rollout = local_envs * self.steps_per_iteration
        if rollout % self.num_minibatches:
            per_device = f" / {shards.count} devices" if shards.count > 1 else ""
            raise ValueError(
                f"num_envs * steps_per_iteration{per_device} = {rollout} is not divisible by "
                f"num_minibatches={self.num_minibatches}"
            )
        return rollout


@struct.dataclass
class PPOHyperparams:
    """Traced hyperparameters: a sweep over them is a vmap, not a recompile."""

    gamma: jax.Array
    gae_lambda: jax.Array
    clip_eps: jax.Array
    vf_coef: jax.Array
    ent_coef: jax.Array


@struct.dataclass
class Rollout:
    """One iteration's experience, leading axes (steps, envs)."""

    obs: jax.Array
    raw_action: jax.Array
    """The pre-tanh Gaussian sample u; the env received tanh(u)."""
    log_prob: jax.Array
    value: jax.Array
    next_value: jax.Array
    """V of the observation after the step (the terminal one at an episode end)."""
    reward: jax.Array
    terminated: jax.Array
    done: jax.Array
    row: jax.Array
    """Global id of the sample (step * num_envs + env): keys its entropy-estimate noise."""


@struct.dataclass
class PPOState:
    actor_params: Any
    value_params: Any
    opt_state: Any
    obs_stats: RunningStats
    env_state: Any
    key: jax.Array
    hyper: PPOHyperparams
    counters: Counters

    @property
    def policy_params(self) -> PolicyParams:
        return PolicyParams(actor=self.actor_params, obs_stats=self.obs_stats)


def make_ppo(config: PPOConfig, env, shards: Shards = ONE_DEVICE) -> Algorithm:
    """Builds PPO for `env` (an auto-resetting env with brax's interface); `shards` as in
    make_sac. Under data parallelism each device shuffles its own envs' samples into its
    share of every minibatch, so with more than one minibatch the minibatches (not their
    distribution) depend on the device count."""
    cfg = config.validate()
    local_envs = shards.local(cfg.num_envs, "num_envs")
    local_batch = cfg.local_batch(shards)
    action_size = env.action_size
    obs_size = env.observation_size
    actor = GaussianActor(hidden=cfg.hidden, action_size=action_size, activation=cfg.activation)
    critic = ValueNetwork(hidden=cfg.hidden, activation=cfg.activation)
    optimizer = optax.chain(
        optax.clip_by_global_norm(cfg.max_grad_norm),
        optax.inject_hyperparams(optax.adam)(learning_rate=cfg.learning_rate),
    )
    step_batch = batch_step(env)
    batch_size = cfg.num_envs * cfg.steps_per_iteration
    minibatch_size = local_batch // cfg.num_minibatches

    def observe(stats, obs):
        return normalize(stats if cfg.normalize_obs else None, obs)

    def distribution(actor_params, obs):
        """Mean and log standard deviation of the pre-tanh Gaussian."""
        mean, head = actor.apply(actor_params, obs)
        if cfg.softplus_std:
            return mean, jnp.log(jax.nn.softplus(head) + 1e-3)
        return mean, head

    def policy(params: PolicyParams, obs, key, deterministic: bool = False):
        mean, log_std = distribution(params.actor, observe(params.obs_stats, obs))
        if deterministic:
            return jnp.tanh(mean)
        return jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape))

    def init(key) -> PPOState:
        k_actor, k_value, k_env, key = jax.random.split(key, 4)
        dummy = jnp.zeros((1, obs_size))
        params = {"actor": actor.init(k_actor, dummy), "value": critic.init(k_value, dummy)}
        return PPOState(
            actor_params=params["actor"],
            value_params=params["value"],
            opt_state=optimizer.init(params),
            obs_stats=stats_init(obs_size),
            env_state=jax.vmap(env.reset)(shards.row_keys(k_env, local_envs)),
            key=key,
            hyper=PPOHyperparams(
                gamma=jnp.asarray(cfg.gamma, jnp.float32),
                gae_lambda=jnp.asarray(cfg.gae_lambda, jnp.float32),
                clip_eps=jnp.asarray(cfg.clip_eps, jnp.float32),
                vf_coef=jnp.asarray(cfg.vf_coef, jnp.float32),
                ent_coef=jnp.asarray(cfg.ent_coef, jnp.float32),
            ),
            counters=counters_init(),
        )

    def rollout_step(carry, xs):
        env_state, state = carry
        step_index, key = xs
        obs = observe(state.obs_stats, env_state.obs)
        mean, log_std = distribution(state.actor_params, obs)
        normal = functools.partial(jax.random.normal, shape=(action_size,))
        u = mean + jnp.exp(log_std) * jax.vmap(normal)(shards.row_keys(key, local_envs))
        nxt = step_batch(env_state, jnp.tanh(u))
        final_obs = observe(state.obs_stats, nxt.info["final_obs"])
        step = Rollout(
            obs=env_state.obs,
            raw_action=u,
            log_prob=tanh_gaussian_log_prob(mean, log_std, u),
            value=critic.apply(state.value_params, obs),
            next_value=critic.apply(state.value_params, final_obs),
            reward=nxt.reward,
            terminated=nxt.terminated,
            done=nxt.done,
            row=step_index * cfg.num_envs + shards.rows(local_envs),
        )
        return (nxt, state), (step, step_statistics(nxt))

    def loss_fn(params, state: PPOState, mb: Rollout, advantage, target, key):
        obs = observe(state.obs_stats, mb.obs)
        mean, log_std = distribution(params["actor"], obs)
        log_prob = tanh_gaussian_log_prob(mean, log_std, mb.raw_action)
        if cfg.normalize_advantages:  # over the minibatch of every device
            adv_mean, adv_var = shards.moments(advantage)
            advantage = (advantage - adv_mean) / (jnp.sqrt(adv_var) + 1e-8)
        hyper = state.hyper
        policy_loss, stats = losses.clipped_surrogate(
            log_prob, mb.log_prob, advantage, hyper.clip_eps
        )
        value = critic.apply(params["value"], obs)
        v_loss = losses.value_loss(
            value, mb.value, target, hyper.clip_eps if cfg.clip_value else None
        )
        keys = keys_for(key, mb.row)
        entropy = jax.vmap(tanh_gaussian_entropy)(mean, log_std, keys).mean()
        total = policy_loss + hyper.vf_coef * v_loss - hyper.ent_coef * entropy
        return total, {
            "loss/policy": policy_loss,
            "loss/value": v_loss,
            "entropy": entropy,
            **stats,
        }

    def minibatch_step(carry, xs):
        params, opt_state, state = carry
        mb, advantage, target, key = xs
        (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, state, mb, advantage, target, key
        )
        loss, grads = shards.mean((loss, grads))
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        return (params, opt_state, state), {"loss/total": loss, **aux}

    def epoch(carry, key):
        k_perm, k_ent = jax.random.split(key)
        data = carry[3]
        order = jax.random.permutation(jax.random.fold_in(k_perm, shards.index()), local_batch)
        shuffled = jax.tree.map(
            lambda x: x[order].reshape(cfg.num_minibatches, minibatch_size, *x.shape[1:]), data
        )
        keys = jax.random.split(k_ent, cfg.num_minibatches)
        inner, metrics = jax.lax.scan(minibatch_step, carry[:3], (*shuffled, keys))
        return (*inner, data), metrics

    def train_iteration(state: PPOState) -> tuple[PPOState, dict]:
        key, k_roll, k_update = jax.random.split(state.key, 3)
        steps = jnp.arange(cfg.steps_per_iteration)
        (env_state, _), (rollout, step_stats) = jax.lax.scan(
            rollout_step,
            (state.env_state, state),
            (steps, jax.random.split(k_roll, cfg.steps_per_iteration)),
        )
        hyper = state.hyper
        advantage, target = losses.gae(
            rollout.reward, rollout.value, rollout.next_value, rollout.terminated,
            rollout.done, hyper.gamma, hyper.gae_lambda,
        )  # fmt: skip
        flat = jax.tree.map(lambda x: x.reshape(local_batch, *x.shape[2:]), rollout)
        data = (flat, advantage.reshape(-1), target.reshape(-1))
        params = {"actor": state.actor_params, "value": state.value_params}
        stats = state.obs_stats
        if cfg.normalize_obs:  # for the next rollout, and for this update if stats_before_update
            stats = stats_update(stats, flat.obs, shards)
        update_state = state.replace(obs_stats=stats) if cfg.stats_before_update else state
        (params, opt_state, _, _), update_metrics = jax.lax.scan(
            epoch,
            (params, state.opt_state, update_state, data),
            jax.random.split(k_update, cfg.update_epochs),
        )
        counters = state.counters.replace(
            iteration=state.counters.iteration + 1,
            env_steps=state.counters.env_steps + batch_size,
            episodes=state.counters.episodes + shards.sum(rollout.done.sum().astype(jnp.int32)),
            grad_steps=state.counters.grad_steps + cfg.update_epochs * cfg.num_minibatches,
        )
        state = state.replace(
            actor_params=params["actor"],
            value_params=params["value"],
            opt_state=opt_state,
            obs_stats=stats,
            env_state=env_state,
            key=key,
            counters=counters,
        )
        metrics = shards.mean({k: v.mean() for k, v in update_metrics.items()})
        metrics.update(summarise_steps(step_stats, shards))
        metrics.update(
            {
                "value_mean": shards.mean(rollout.value.mean()),
                "advantage_std": jnp.sqrt(shards.moments(advantage.reshape(-1))[1]),
                "env_steps": counters.env_steps,
                "episodes": counters.episodes,
                "grad_steps": counters.grad_steps,
                "iteration": counters.iteration,
            }
        )
        finite = {
            "actor parameters": all_finite(state.actor_params),
            "value parameters": all_finite(state.value_params),
            "policy loss": jnp.isfinite(metrics["loss/policy"]),
            "value loss": jnp.isfinite(metrics["loss/value"]),
        }
        metrics.update({f"finite/{k}": v for k, v in finite.items()})
        return state, metrics

    return Algorithm(
        config=cfg, init=init, prefill=lambda state: state, train_iteration=train_iteration,
        policy=policy, set_learning_rates=set_clipped_adam_rate, learning_rates=("learning_rate",),
    )  # fmt: skip
