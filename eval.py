"""Evaluate a trained run: `python eval.py RUN_DIR [--episodes 500] [--scene dense]`."""

import dataclasses
import json
import pathlib
import sys

import flax.serialization
import jax
import tyro

import envs
from adasac_jax.algorithms import make_algorithm
from adasac_jax.checkpoint import CheckpointError
from adasac_jax.trainer import evaluate_policy, scene_config, validate


@dataclasses.dataclass
class EvalArgs:
    """Deterministic test episodes of a run's final policy on fresh layouts."""

    run_dir: tyro.conf.Positional[str]
    """Run directory written by train.py."""
    episodes: int = 500
    """Test episodes (the paper uses 500)."""
    scene: str | None = None
    """Evaluate on another scene than the training one (for example dense)."""


def main() -> int:
    args = tyro.cli(EvalArgs)
    run = pathlib.Path(args.run_dir)
    try:
        if not (run / "config.json").exists() or not (run / "policy.msgpack").exists():
            raise CheckpointError(
                f"{run} is not a finished run (config.json or policy.msgpack missing)"
            )
        cfg = json.loads((run / "config.json").read_text())
        cfg["hidden"] = tuple(cfg["hidden"])
        if args.scene is not None:
            cfg["scene"] = args.scene
        cfg["eval_episodes"] = args.episodes
        scene = scene_config(cfg)
        validate(cfg)
        algo = make_algorithm(cfg["algo"], cfg, envs.AutoReset(envs.NavEnv(scene)))
        template = jax.eval_shape(algo.init, jax.random.PRNGKey(0)).policy_params
        template = jax.tree.map(lambda x: jax.numpy.zeros(x.shape, x.dtype), template)
        try:
            params = flax.serialization.from_bytes(template, (run / "policy.msgpack").read_bytes())
        except Exception as err:
            raise CheckpointError(
                f"{run / 'policy.msgpack'} is corrupt ({type(err).__name__})"
            ) from err
        summary = evaluate_policy(algo.policy, params, scene, cfg)
    except (ValueError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
