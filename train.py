"""Train SAC, improved SAC or their ablations on an MJX navigation scene.

python train.py --algo improved_sac            # CPU preset on a CPU, GPU preset on a GPU
python train.py --algo sac --preset paper      # Table 1 of the paper
python train.py --resume runs/improved_sac_dynamic_s0
"""

import sys

from adasac_jax import runtime

runtime.apply_defaults()  # before JAX starts; variables the user set are left alone

import tyro  # noqa: E402

from adasac_jax.checkpoint import CheckpointError  # noqa: E402
from adasac_jax.trainer import TrainArgs, TrainingDiverged, train  # noqa: E402


def main() -> int:
    args = tyro.cli(TrainArgs)
    try:
        summary = train(args)
    except TrainingDiverged as err:
        print(f"error: training stopped: {err}", file=sys.stderr)
        return 3
    except (ValueError, CheckpointError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    ev = summary["eval"]
    print(
        f"success {ev['success_rate']['value']:.3f} "
        f"[{ev['success_rate']['low']:.3f}, {ev['success_rate']['high']:.3f}] "
        f"collision {ev['collision_rate']['value']:.3f} timeout {ev['timeout_rate']['value']:.3f} "
        f"over {int(ev['episodes']['value'])} test episodes; "
        f"{summary['env_steps']} env steps, {summary['episodes']} episodes, "
        f"{summary['wall_time']:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
