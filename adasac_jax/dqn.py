"""Deep Q-learning over the env's discrete action set (the paper's Q-learning baseline).

`make_dqn(config, env)` returns an `Algorithm`. The network outputs Q(s, .) for every row of
`env.discrete_actions`; the buffer stores the chosen index; the policy returns the
continuous action that the index stands for, so training, evaluation and eval.py drive the
env exactly as for SAC. Per iteration: `steps_per_iteration` times, step all envs with an
epsilon-greedy action (epsilon decays linearly with env steps), store the transitions, take
`grad_updates_per_step` gradient steps on the TD loss; the target network follows by Polyak
averaging.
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
from adasac_jax.buffer import BufferState, Transition, buffer_init, buffer_rows, buffer_sample
from adasac_jax.gradients import gradient_step
from adasac_jax.networks import QNetwork
from adasac_jax.normalizer import RunningStats, normalize, stats_init
from adasac_jax.offpolicy import example_transition, make_collector, make_prefill, run_updates
from adasac_jax.parallel import ONE_DEVICE, Shards, row_keys
from adasac_jax.rollout import Counters, all_finite, counters_init, summarise_steps


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Static configuration: shapes, counts and switches (changing one recompiles)."""

    num_envs: int = 64
    batch_size: int = 256
    buffer_size: int = 100_000
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    """Hidden-layer activation of every network (networks.ACTIVATIONS)."""
    grad_updates_per_step: int = 2
    steps_per_iteration: int = 50
    learning_starts: int = 5_000
    normalize_obs: bool = True
    double_q: bool = False
    """Pick a' with the online network and evaluate it with the target (off: the paper's max)."""
    max_grad_norm: float = 10.0
    # Initial values of the traced hyperparameters (DQNHyperparams).
    learning_rate: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_steps: int = 100_000
    """Env steps over which epsilon falls linearly from eps_start to eps_end."""

    def validate(self) -> DQNConfig:
        config_checks.positive(self, "num_envs", "batch_size", "buffer_size",
                               "grad_updates_per_step", "steps_per_iteration",
                               "eps_decay_steps")  # fmt: skip
        config_checks.network(self)
        config_checks.greater_than_zero(self, "learning_rate", "tau", "max_grad_norm")
        config_checks.in_unit_interval(self, "gamma", "eps_start", "eps_end")
        config_checks.replay(self)
        return self


@struct.dataclass
class DQNHyperparams:
    """Traced hyperparameters: a sweep over them is a vmap, not a recompile."""

    gamma: jax.Array
    tau: jax.Array
    eps_start: jax.Array
    eps_end: jax.Array
    eps_decay_steps: jax.Array


@struct.dataclass
class DQNState:
    q_params: Any
    target_q_params: Any
    opt_state: Any
    obs_stats: RunningStats
    buffer: BufferState
    env_state: Any
    key: jax.Array
    hyper: DQNHyperparams
    counters: Counters

    @property
    def policy_params(self) -> PolicyParams:
        return PolicyParams(actor=self.q_params, obs_stats=self.obs_stats)


def epsilon(hyper: DQNHyperparams, env_steps: jax.Array) -> jax.Array:
    """Linear decay from eps_start to eps_end over eps_decay_steps env steps, then constant."""
    frac = jnp.clip(env_steps / hyper.eps_decay_steps, 0.0, 1.0)
    return hyper.eps_start + frac * (hyper.eps_end - hyper.eps_start)


def make_dqn(config: DQNConfig, env, shards: Shards = ONE_DEVICE) -> Algorithm:
    """Builds deep Q-learning for `env` (auto-resetting, with a `discrete_actions` table);
    `shards` as in make_sac."""
    cfg = config.validate()
    local_envs = shards.local(cfg.num_envs, "num_envs")
    shards.local(cfg.batch_size, "batch_size")
    buffer_capacity = buffer_rows(cfg.buffer_size, cfg.num_envs) * local_envs
    table = jnp.asarray(env.discrete_actions, jnp.float32)
    num_actions = table.shape[0]
    obs_size = env.observation_size
    q_net = QNetwork(hidden=cfg.hidden, num_actions=num_actions, activation=cfg.activation)
    optimizer = optax.chain(
        optax.clip_by_global_norm(cfg.max_grad_norm),
        optax.inject_hyperparams(optax.adam)(learning_rate=cfg.learning_rate),
    )

    def observe(stats, obs):
        return normalize(stats if cfg.normalize_obs else None, obs)

    def greedy(params: PolicyParams, obs):
        return jnp.argmax(q_net.apply(params.actor, observe(params.obs_stats, obs)), axis=-1)

    def explore(index, keys, eps):
        """Epsilon-greedy over a batch of greedy indices, one key per row."""

        def one(index, key):
            k_coin, k_random = jax.random.split(key)
            random = jax.random.randint(k_random, (), 0, num_actions)
            return jnp.where(jax.random.uniform(k_coin) < eps, random, index)

        return jax.vmap(one)(index, keys)

    def policy(params: PolicyParams, obs, key, deterministic: bool = False):
        index = greedy(params, obs)
        if not deterministic:
            index = explore(index, row_keys(key, index.shape[0]), cfg.eps_end)
        return table[index]

    def init(key) -> DQNState:
        k_q, k_env, key = jax.random.split(key, 3)
        q_params = q_net.init(k_q, jnp.zeros((1, obs_size)))
        return DQNState(
            q_params=q_params,
            target_q_params=q_params,
            opt_state=optimizer.init(q_params),
            obs_stats=stats_init(obs_size),
            buffer=buffer_init(
                buffer_capacity, local_envs, example_transition(obs_size, (), jnp.int32)
            ),
            env_state=jax.vmap(env.reset)(shards.row_keys(k_env, local_envs)),
            key=key,
            hyper=DQNHyperparams(
                gamma=jnp.asarray(cfg.gamma, jnp.float32),
                tau=jnp.asarray(cfg.tau, jnp.float32),
                eps_start=jnp.asarray(cfg.eps_start, jnp.float32),
                eps_end=jnp.asarray(cfg.eps_end, jnp.float32),
                eps_decay_steps=jnp.asarray(cfg.eps_decay_steps, jnp.float32),
            ),
            counters=counters_init(),
        )

    collect = make_collector(env, cfg.num_envs, cfg.normalize_obs, shards)

    def random_action(key):
        draw = functools.partial(jax.random.randint, shape=(), minval=0, maxval=num_actions)
        index = jax.vmap(draw)(shards.row_keys(key, local_envs))
        return table[index], index

    prefill = make_prefill(collect, cfg.num_envs, cfg.learning_starts, random_action)

    def loss_fn(q_params, state: DQNState, batch: Transition):
        obs = observe(state.obs_stats, batch.obs)
        next_obs = observe(state.obs_stats, batch.next_obs)
        next_q = q_net.apply(state.target_q_params, next_obs)
        if cfg.double_q:
            best = jnp.argmax(q_net.apply(q_params, next_obs), axis=-1)
            next_q = jnp.take_along_axis(next_q, best[:, None], axis=-1)
        target = losses.q_learning_target(batch.reward, batch.terminated, next_q, state.hyper.gamma)
        q = jnp.take_along_axis(q_net.apply(q_params, obs), batch.action[:, None], axis=-1)[:, 0]
        return losses.td_loss(q, target), q.mean()

    def sample_batch(buffer, key) -> Transition:
        return buffer_sample(buffer, key, cfg.batch_size, shards)

    def update(state: DQNState, key_batch) -> tuple[DQNState, dict]:
        _, batch = key_batch  # batch = sample_batch(state.buffer, key)
        loss, q_mean, q_params, opt_state = gradient_step(
            loss_fn, state.q_params, state.opt_state, optimizer, state, batch, shards=shards
        )
        state = state.replace(
            q_params=q_params,
            opt_state=opt_state,
            target_q_params=losses.polyak(state.target_q_params, q_params, state.hyper.tau),
        )
        return state, {"loss/td": loss, "q_mean": q_mean}

    def train_step(state: DQNState, _) -> tuple[DQNState, tuple[dict, dict]]:
        key, k_act, k_update = jax.random.split(state.key, 3)
        eps = epsilon(state.hyper, state.counters.env_steps)
        keys = shards.row_keys(k_act, local_envs)
        index = explore(greedy(state.policy_params, state.env_state.obs), keys, eps)
        state, step_stats = collect(state.replace(key=key), table[index], index)
        keys = jax.random.split(k_update, cfg.grad_updates_per_step)
        state, update_metrics = run_updates(update, sample_batch, state, keys)
        return state, (step_stats, {**update_metrics, "epsilon": eps})

    def train_iteration(state: DQNState) -> tuple[DQNState, dict]:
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
        metrics.update(
            {
                "env_steps": counters.env_steps,
                "episodes": counters.episodes,
                "grad_steps": counters.grad_steps,
                "iteration": counters.iteration,
            }
        )
        finite = {
            "Q-network parameters": all_finite(state.q_params),
            "TD loss": jnp.isfinite(metrics["loss/td"]),
        }
        metrics.update({f"finite/{k}": v for k, v in finite.items()})
        return state, metrics

    return Algorithm(
        config=cfg, init=init, prefill=prefill, train_iteration=train_iteration,
        policy=policy, set_learning_rates=set_clipped_adam_rate, learning_rates=("learning_rate",),
    )  # fmt: skip
