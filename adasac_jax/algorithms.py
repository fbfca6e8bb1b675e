"""Algorithm names and presets.

The four SAC variants differ only in two switches:

| name | adaptive reward weighting | adaptive policy learning rate |
|---|---|---|
| sac | no (fixed) | no |
| sac_ar | yes | no |
| sac_alr | no (fixed) | yes |
| improved_sac | yes | yes |
"""

from __future__ import annotations

import dataclasses

SAC_VARIANTS = {
    "sac": (False, False),
    "sac_ar": (True, False),
    "sac_alr": (False, True),
    "improved_sac": (True, True),
}
ALGORITHMS = tuple(SAC_VARIANTS)


@dataclasses.dataclass(frozen=True)
class Switches:
    adaptive_reward: bool
    adaptive_lr: bool


def switches(algo: str) -> Switches:
    if algo not in SAC_VARIANTS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    reward, lr = SAC_VARIANTS[algo]
    return Switches(adaptive_reward=reward, adaptive_lr=lr)


# Presets give every training field a value; command-line flags override them.
#
# cpu   : finishes in minutes on two CPU cores (the README states what it reaches).
# paper : Table 1 of the paper (lr 3e-4, gamma 0.95, beta 0.2 fixed, batch 128, 1000 training
#         episodes, d_safe 0.5 m). 4 envs and 4 gradient updates per env step keep one update
#         per transition, as in sequential SAC; an iteration is 25 env steps of the 4 envs, so
#         the 1000-episode budget spans hundreds of iterations (about one episode each).
# gpu   : throughput on one GPU: many envs, big batches, several updates per env step.
PRESETS: dict[str, dict] = {
    "cpu": dict(
        num_envs=32,
        batch_size=256,
        buffer_size=200_000,
        hidden=(256, 256),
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
        total_env_steps=200_000,
        total_episodes=None,
    ),
    "paper": dict(
        num_envs=4,
        batch_size=128,
        buffer_size=200_000,
        hidden=(256, 256),
        grad_updates_per_step=4,
        steps_per_iteration=25,
        learning_starts=2_000,
        actor_lr=3e-4,
        critic_lr=3e-4,
        alpha_lr=3e-4,
        gamma=0.95,
        tau=0.005,
        init_alpha=0.2,
        learn_alpha=False,
        total_env_steps=None,
        total_episodes=1000,
    ),
    "gpu": dict(
        num_envs=2048,
        batch_size=2048,
        buffer_size=2_000_000,
        hidden=(256, 256),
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
        total_env_steps=5_000_000,
        total_episodes=None,
    ),
}
