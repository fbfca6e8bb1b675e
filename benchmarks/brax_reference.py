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
Brax's own wrappers (episode counter, auto-reset to the cached first state of each env)
replace our AutoReset inside its trainers.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from adasac_jax import runtime

runtime.import_mjx_quietly()  # before brax imports mujoco.mjx

from brax.envs import base as brax_base  # noqa: E402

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
