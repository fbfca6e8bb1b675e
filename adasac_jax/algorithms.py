"""Algorithm names, how to build each one, and the presets.

The four SAC variants differ only in two switches:

| name | adaptive reward weighting | adaptive policy learning rate |
|---|---|---|
| sac | no (fixed) | no |
| sac_ar | yes | no |
| sac_alr | no (fixed) | yes |
| improved_sac | yes | yes |

`ppo` and `qlearning` are the paper's other baselines (fixed reward weights, fixed rates).
"""

from __future__ import annotations

import dataclasses

from adasac_jax.agent import Algorithm
from adasac_jax.dqn import DQNConfig, make_dqn
from adasac_jax.parallel import ONE_DEVICE, Shards
from adasac_jax.ppo import PPOConfig, make_ppo
from adasac_jax.sac import SACConfig, make_sac

SAC_VARIANTS = {
    "sac": (False, False),
    "sac_ar": (True, False),
    "sac_alr": (False, True),
    "improved_sac": (True, True),
}
ALGORITHMS = (*SAC_VARIANTS, "ppo", "qlearning")
FAMILIES = {**{name: "sac" for name in SAC_VARIANTS}, "ppo": "ppo", "qlearning": "qlearning"}
CONFIGS = {"sac": SACConfig, "ppo": PPOConfig, "qlearning": DQNConfig}
FACTORIES = {"sac": make_sac, "ppo": make_ppo, "qlearning": make_dqn}


@dataclasses.dataclass(frozen=True)
class Switches:
    adaptive_reward: bool
    adaptive_lr: bool


def family(algo: str) -> str:
    """ "sac", "ppo" or "qlearning"; a clear error for an unknown name."""
    if algo not in FAMILIES:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    return FAMILIES[algo]


def switches(algo: str) -> Switches:
    family(algo)
    reward, lr = SAC_VARIANTS.get(algo, (False, False))
    return Switches(adaptive_reward=reward, adaptive_lr=lr)


def algorithm_config(algo: str, values: dict):
    """The algorithm's validated config from a dict that may hold other fields too."""
    cls = CONFIGS[family(algo)]
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {k: v for k, v in values.items() if k in fields}
    if cls is SACConfig:
        kwargs["adaptive_lr"] = switches(algo).adaptive_lr
    return cls(**kwargs).validate()


def check_devices(algo: str, values: dict, devices: int) -> None:
    """A ValueError naming the numbers unless the config splits evenly over `devices`."""
    if devices < 1:
        raise ValueError(f"devices must be positive, got {devices}")
    config = algorithm_config(algo, values)
    shards = Shards(count=devices)
    if isinstance(config, PPOConfig):
        config.local_batch(shards)
        return
    shards.local(config.num_envs, "num_envs")
    shards.local(config.batch_size, "batch_size")


def make_algorithm(algo: str, values: dict, env, shards: Shards = ONE_DEVICE) -> Algorithm:
    """The algorithm's functions; with `shards.count > 1`, one device's part of a
    data-parallel program (run them with adasac_jax.parallel.data_parallel)."""
    return FACTORIES[family(algo)](algorithm_config(algo, values), env, shards)


# Presets give every training field of an algorithm family a value; flags override them.
# Budgets (total_env_steps / total_episodes) are part of the preset.
#
# cpu   : finishes in minutes on two CPU cores (the README states what it reaches).
# paper : Table 1 of the paper for every algorithm: learning rate 0.01 (Q-learning) and 3e-4
#         (PPO, SAC, improved SAC), gamma 0.95, SAC's beta 0.2 fixed, batch 128, the same
#         (256, 256) network, 1000 training episodes (d_safe 0.5 m is the scene default).
#         4 envs and 4 gradient updates per env step keep one update per transition for the
#         off-policy methods, as in sequential training; PPO's minibatch is the batch of 128.
# gpu   : throughput on one GPU: many envs, big batches. Not yet tuned by a sweep: the values
#         follow Brax's and MuJoCo Playground's defaults for tasks of this size.
# smoke : seconds on a CPU (tiny networks, 8 envs): for tests and for trying the pipeline.
# Every network uses ReLU except in PPO's cpu and gpu presets and the SAC family's cpu preset,
# which use swish: on the cpu preset it lifted PPO's success by 4 to 5 points over 3
# seeds (docs/baselines.md) and improved SAC's by 1.4 to 4.4 over 4 (docs/lab/benchmarks.md).
# Every observation holds the paper's one lidar scan except in the SAC family's gpu preset,
# which appends the scan before (`lidar_frames`, a scene field).
_SHARED = {
    "smoke": dict(
        hidden=(32, 32), activation="relu", lidar_frames=1, total_env_steps=960,
        total_episodes=None,
    ),
    "cpu": dict(
        hidden=(256, 256), activation="relu", lidar_frames=1, total_env_steps=200_000,
        total_episodes=None,
    ),
    "paper": dict(
        hidden=(256, 256), activation="relu", lidar_frames=1, gamma=0.95, total_env_steps=None,
        total_episodes=1000,
    ),
    "gpu": dict(
        hidden=(256, 256), activation="relu", lidar_frames=1, total_env_steps=5_000_000,
        total_episodes=None,
    ),
}  # fmt: skip
_SAC = {
    "smoke": dict(
        num_envs=8,
        batch_size=64,
        buffer_size=5_000,
        grad_updates_per_step=1,
        steps_per_iteration=10,
        learning_starts=160,
        actor_lr=3e-4,
        critic_lr=3e-4,
        alpha_lr=3e-4,
        gamma=0.99,
        tau=0.005,
        init_alpha=0.2,
        learn_alpha=True,
        lr_mode="paper",
        lr_window=10,  # one iteration's updates: steps_per_iteration x grad_updates_per_step
    ),
    "cpu": dict(
        num_envs=32,
        batch_size=256,
        # 1M, not the 200k the budget fills: a run extended past 200k env steps keeps its
        # first transitions (over four seeds 92% mean success from 404k to 844k env steps
        # against 87% with 200k, docs/lab/benchmarks.md).
        buffer_size=1_000_000,
        grad_updates_per_step=2,
        steps_per_iteration=25,
        learning_starts=4_000,
        actor_lr=3e-4,
        critic_lr=3e-4,
        alpha_lr=3e-4,
        gamma=0.99,
        tau=0.005,
        init_alpha=0.2,
        learn_alpha=True,
        lr_mode="paper",
        lr_window=50,  # one iteration's updates: steps_per_iteration x grad_updates_per_step
        activation="swish",
    ),
    "paper": dict(
        num_envs=4,
        batch_size=128,
        buffer_size=200_000,
        grad_updates_per_step=4,
        steps_per_iteration=25,
        learning_starts=2_000,
        actor_lr=3e-4,
        critic_lr=3e-4,
        alpha_lr=3e-4,
        tau=0.005,
        init_alpha=0.2,
        learn_alpha=False,
        lr_mode="paper",
        lr_window=100,  # one iteration's updates: steps_per_iteration x grad_updates_per_step
    ),
    "gpu": dict(
        num_envs=2048,
        batch_size=2048,
        # 5M, the preset's whole budget, not 2M: on seeds 1 and 2 improved SAC's success
        # fell back from its 90% crossing once the 2M began to be overwritten, and held with 5M
        # (mean over 2.6M to 5.2M env steps 92.6% / 95.2% against 86.8% / 91.4%,
        # docs/lab/benchmarks.md). The training state is 2.1 GiB with two scans (1.2 with one); a
        # checkpoint holds the rows written.
        buffer_size=5_000_000,
        grad_updates_per_step=4,
        steps_per_iteration=10,
        learning_starts=40_000,
        actor_lr=6e-4,
        critic_lr=6e-4,
        alpha_lr=6e-4,
        gamma=0.99,
        tau=0.01,
        init_alpha=0.2,
        learn_alpha=True,
        lr_mode="paper",
        lr_window=40,  # one iteration's updates: steps_per_iteration x grad_updates_per_step
        # Two scans: over six seeds improved SAC first reached 90% at 2.18M env steps
        # on average against 2.60M with one, 3.2 to 4.2 points higher from 1.06M to 2.09M and
        # level at 3.11M; plain SAC 2.26M against 2.86M (docs/lab/benchmarks.md). The observation
        # grows from 31 to 55 floats.
        lidar_frames=2,
    ),
}
_PPO = {
    "smoke": dict(
        num_envs=8,
        steps_per_iteration=10,
        num_minibatches=2,
        update_epochs=2,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_eps=0.2,
        vf_coef=0.5,
        ent_coef=0.005,
        max_grad_norm=0.5,
        clip_value=True,
        softplus_std=False,
        stats_before_update=False,
    ),
    "cpu": dict(
        num_envs=64,
        steps_per_iteration=32,
        num_minibatches=8,
        update_epochs=4,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_eps=0.2,
        vf_coef=0.5,
        ent_coef=0.005,
        max_grad_norm=0.5,
        clip_value=True,
        softplus_std=False,
        stats_before_update=False,
        activation="swish",
        total_env_steps=1_000_000,
    ),
    "paper": dict(
        num_envs=4,
        steps_per_iteration=128,
        num_minibatches=4,
        update_epochs=10,
        learning_rate=3e-4,
        gae_lambda=0.95,
        clip_eps=0.2,
        vf_coef=0.5,
        ent_coef=0.005,
        max_grad_norm=0.5,
        clip_value=True,
        softplus_std=False,
        stats_before_update=False,
    ),
    # Brax's PPO with the same values reaches 92% at 4.3M env steps where ours with exp
    # standard deviations and the merge after the update peaked at 78% in 8.5M (seed 0,
    # docs/baselines.md). Brax's softplus standard deviation gained 9.4 and 3.9 points at
    # 1.06M and 2.13M env steps, and its order of the statistics merge 7.0 and 12.2 more
    # (means over seeds 0 to 3): level with Brax's PPO at 2.13M; 90%
    # passed by 4.26M env steps on 3 of 5 seeds, a fourth at 7.45M (on the cpu preset that
    # order was worse). A learning rate of 6e-4 or 1e-3, or 8 epochs, was no better there.
    "gpu": dict(
        num_envs=4096,
        steps_per_iteration=20,
        num_minibatches=32,
        update_epochs=4,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_eps=0.2,
        vf_coef=0.5,
        ent_coef=0.005,
        max_grad_norm=0.5,
        clip_value=True,
        softplus_std=True,
        stats_before_update=True,
        activation="swish",
        total_env_steps=50_000_000,
    ),
}
_QLEARNING = {
    "smoke": dict(
        num_envs=8, batch_size=64, buffer_size=5_000, grad_updates_per_step=1,
        steps_per_iteration=10, learning_starts=160, learning_rate=3e-4, gamma=0.99,
        tau=0.005, eps_start=1.0, eps_end=0.05, eps_decay_steps=400, double_q=False,
        max_grad_norm=10.0,
    ),
    "cpu": dict(
        num_envs=32, batch_size=256, buffer_size=200_000, grad_updates_per_step=2,
        steps_per_iteration=25, learning_starts=4_000, learning_rate=3e-4, gamma=0.99,
        tau=0.005, eps_start=1.0, eps_end=0.05, eps_decay_steps=100_000, double_q=False,
        max_grad_norm=10.0,
    ),
    "paper": dict(
        num_envs=4, batch_size=128, buffer_size=200_000, grad_updates_per_step=4,
        steps_per_iteration=25, learning_starts=2_000, learning_rate=0.01, tau=0.005,
        eps_start=1.0, eps_end=0.05, eps_decay_steps=50_000, double_q=False, max_grad_norm=10.0,
    ),
    "gpu": dict(
        num_envs=2048, batch_size=2048, buffer_size=2_000_000, grad_updates_per_step=4,
        steps_per_iteration=10, learning_starts=40_000, learning_rate=3e-4, gamma=0.99,
        tau=0.01, eps_start=1.0, eps_end=0.05, eps_decay_steps=1_000_000, double_q=False,
        max_grad_norm=10.0,
    ),
}  # fmt: skip
PRESETS: dict[str, dict[str, dict]] = {
    preset: {
        "sac": {**_SHARED[preset], **_SAC[preset]},
        "ppo": {**_SHARED[preset], **_PPO[preset]},
        "qlearning": {**_SHARED[preset], **_QLEARNING[preset]},
    }
    for preset in _SHARED
}
"""PRESETS[preset][family]: every training field of that algorithm family."""


def preset_values(preset: str, algo: str) -> dict:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of auto, {', '.join(PRESETS)}")
    return dict(PRESETS[preset][family(algo)])


TRAIN_FIELDS = tuple(sorted({k for table in PRESETS.values() for v in table.values() for k in v}))
"""Every field some algorithm's preset sets (the training flags of train.py)."""
