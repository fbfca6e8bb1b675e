"""What the paper's Tables 2 and 3 compare: the arms (an algorithm and the flags that make it
one arm), their labels and the paper's numbers."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Arm:
    algo: str
    """train.py --algo of the arm."""
    label: str
    flags: tuple[tuple[str, object], ...] = ()
    """TrainArgs fields the arm sets beside the preset's."""
    note: str = ""


ARMS = {
    "qlearning": Arm("qlearning", "Q-learning"),
    "qlearning_lr3e-4": Arm(
        "qlearning",
        "Q-learning, lr 3e-4",
        (("learning_rate", 3e-4),),
        "our deviation from Table 1 (the paper's 0.01 is the row above)",
    ),
    "ppo": Arm("ppo", "PPO"),
    "sac": Arm("sac", "SAC"),
    "sac_ar": Arm("sac_ar", "SAC + adaptive reward"),
    "sac_alr": Arm("sac_alr", "SAC + adaptive LR"),
    "improved_sac": Arm("improved_sac", "Improved SAC"),
    "sac_fixed_avg": Arm(
        "sac",
        "SAC, fixed weights = improved SAC's mean",
        note="control: fixed weights equal to the time-average of improved SAC's adaptive "
        "weights on the same preset (separates adaptation from re-weighting)",
    ),
}
"""Every arm experiments.py can train; sac_fixed_avg's weights are set when it starts."""

TABLES = {
    "table2": ("qlearning", "qlearning_lr3e-4", "ppo", "sac", "improved_sac"),
    "table3": ("sac", "sac_ar", "sac_alr", "improved_sac", "sac_fixed_avg"),
}
REFERENCES = ("sac", "improved_sac")
"""Every other arm of a table is compared with each of these (paired by seed)."""

# The paper's reported values: (success %, convergence episodes, average converged reward).
PAPER = {
    "qlearning": (78.3, 682, 86.42),
    "ppo": (85.6, 526, 92.75),
    "sac": (89.2, 458, 96.38),
    "improved_sac": (91.0, 328, 102.64),
    "sac_ar": (90.1, 396, None),
    "sac_alr": (89.7, 362, None),
}


def label(arm: str) -> str:
    return ARMS[arm].label if arm in ARMS else arm
