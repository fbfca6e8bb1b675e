"""Train SAC, improved SAC or their ablations on an MJX navigation scene.

python train.py --algo improved_sac            # CPU preset on a CPU, GPU preset on a GPU
python train.py --algo sac --preset paper      # Table 1 of the paper
python train.py --algo sac --preset paper --seeds 0-9   # ten seeds in one program
python train.py --resume runs/improved_sac_dynamic_s0
"""

import sys

from adasac_jax import runtime

runtime.apply_defaults()  # before JAX starts; variables the user set are left alone

import tyro  # noqa: E402

from adasac_jax.checkpoint import CheckpointError  # noqa: E402
from adasac_jax.config import TrainArgs, given_flags  # noqa: E402
from adasac_jax.loop import Interrupted, TrainingDiverged  # noqa: E402
from adasac_jax.trainer import train_runs  # noqa: E402


def main() -> int:
    args = tyro.cli(TrainArgs)
    try:
        outcomes = train_runs(args, given_flags(args, sys.argv[1:]))
    except Interrupted as err:
        print(str(err), file=sys.stderr)
        return 130
    except TrainingDiverged as err:
        print(f"\nerror: training stopped: {err}", file=sys.stderr)
        return 3
    except (ValueError, CheckpointError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    status = 0
    for outcome in outcomes:
        if outcome.error is not None:
            print(f"error: {outcome.run_dir}: training stopped: {outcome.error}", file=sys.stderr)
            status = 3
            continue
        summary = outcome.summary
        ev = summary["eval"]
        print(
            f"{outcome.run_dir}: success {ev['success_rate']['value']:.3f} "
            f"[{ev['success_rate']['low']:.3f}, {ev['success_rate']['high']:.3f}] "
            f"collision {ev['collision_rate']['value']:.3f} "
            f"timeout {ev['timeout_rate']['value']:.3f} "
            f"over {int(ev['episodes']['value'])} test episodes; "
            f"{summary['env_steps']} env steps, {summary['episodes']} episodes"
        )
    if outcomes and outcomes[0].summary is not None:
        t = outcomes[0].summary["timings"]
        print(
            f"{t['total_s']:.0f} s in all: compile and prefill {t['compile_and_prefill_s']:.0f} s, "
            f"training {t['training_s']:.0f} s, final tests {t['final_tests_s']:.0f} s"
        )
    return status


if __name__ == "__main__":
    sys.exit(main())
