"""Export a run's deterministic policy for a robot: plain weights (.npz) or ONNX.

python export.py runs/improved_sac_dynamic_s0                      # policy.npz in the run
python export.py runs/improved_sac_dynamic_s0 --format onnx        # policy.onnx
python export.py runs/ppo_dynamic_s0 --checkpoint 40 --out ppo40.onnx --format onnx

The file maps the raw observation to (linear m/s, angular rad/s), normaliser included;
adasac_jax.deploy.Controller drives a robot with it from a lidar scan and odometry, with
numpy (and onnxruntime for .onnx) alone. docs/deploy.md says how.
"""

import dataclasses
import pathlib
import sys

from adasac_jax import runtime

runtime.apply_defaults()  # the same JAX settings as train.py, before JAX starts

import numpy as np  # noqa: E402
import tyro  # noqa: E402

from adasac_jax.checkpoint import CheckpointError  # noqa: E402


@dataclasses.dataclass
class ExportArgs:
    """Write a run's deterministic policy (normaliser, network, action scaling) to a file."""

    run_dir: tyro.conf.Positional[str]
    """Run directory written by train.py."""
    format: str = "npz"
    """npz (read by adasac_jax.deploy with numpy alone) or onnx (any ONNX runtime)."""
    checkpoint: int | None = None
    """Export the policy of this checkpoint (an iteration) instead of the final one."""
    out: str | None = None
    """Output file (default: RUN_DIR/policy.<format>, or policy_<checkpoint>.<format>)."""
    check: int = 1000
    """Compare the file's actions with the JAX policy's on this many observations of the
    run's scene (0: skip); the largest difference is printed."""


def main() -> int:
    args = tyro.cli(ExportArgs)
    try:
        from adasac_jax import deploy, export
        from adasac_jax.api import load_policy

        if args.format not in export.FORMATS:
            raise ValueError(f"unknown format {args.format!r}; choose one of "
                             f"{', '.join(export.FORMATS)}")  # fmt: skip
        if args.check < 0:
            raise ValueError(f"check must be 0 or positive, got {args.check}")
        policy = load_policy(args.run_dir, checkpoint=args.checkpoint)
        stem = "policy" if args.checkpoint is None else f"policy_{args.checkpoint}"
        out = pathlib.Path(args.out or pathlib.Path(args.run_dir) / f"{stem}.{args.format}")
        if not out.parent.is_dir():
            raise ValueError(f"--out {out}: folder {out.parent} does not exist")
        export.export(policy, out, args.format)
        line = f"{out}: {policy.algo} policy, {args.format}"
        if args.check:
            obs = export.sample_observations(policy, args.check)
            expected = np.asarray(policy(obs)) * np.asarray(export.max_speeds(policy))
            got = deploy.load(out)(obs)
            line += f"; max |difference| from the JAX policy {np.abs(got - expected).max():.2e}"
            line += f" over {args.check} observations"
        print(line)
    except (ValueError, CheckpointError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
