"""Which `while` loops a compiled program holds, and whether XLA knows their trip counts.

    python benchmarks/loop_census.py                  # the default scene's auto-reset step
    python benchmarks/loop_census.py --algo sac       # SAC's training iteration (gpu preset)

A loop whose trip count XLA does not know depends on data (MJX's constraint solver stops once
every env has converged; the auto-reset loops over chunks of the envs that finished). Unless
XLA records it into a CUDA graph, the GPU runtime copies such a loop's condition to the host on
every trip and waits for it. (On an H200 that did not limit the env step: recording WHILE and
CONDITIONAL into CUDA graphs changed its rate by 2% to 4%, docs/lab/benchmarks.md, 2026-12-20.)
Compiles for the default backend (the CPU where there is no GPU); one row per loop, by the name
of the JAX operation it came from.
"""

from __future__ import annotations

import argparse
import re

import jax
import jax.numpy as jnp
from common import hardware

import envs
from adasac_jax import trainer

TRIP_COUNT = re.compile(r'known_trip_count":\{"n":"(\d+)"')
OP_NAME = re.compile(r'op_name="([^"]*)"')


def census(hlo_text: str) -> list[tuple[str, str]]:
    """(operation name, known trip count or `unknown`) of every while loop in optimised HLO."""
    rows = []
    for line in hlo_text.splitlines():
        if not re.search(r"= .* while\(", line):
            continue
        count, name = TRIP_COUNT.search(line), OP_NAME.search(line)
        rows.append((name.group(1) if name else "?", count.group(1) if count else "unknown"))
    return rows


def env_step_hlo(cfg: dict, num_envs: int) -> str:
    env = envs.AutoReset(envs.NavEnv(trainer.scene_config(cfg)))
    states = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(0), num_envs))
    actions = jax.ShapeDtypeStruct((num_envs, env.action_size), jnp.float32)
    return jax.jit(env.step_batch).lower(states, actions).compile().as_text()


def iteration_hlo(cfg: dict) -> str:
    _, init, _, iterate = trainer.compiled_program(cfg)
    return iterate.lower(jax.eval_shape(init, jax.random.PRNGKey(0))).compile().as_text()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default=None, help="a training iteration instead of the env step")
    parser.add_argument("--preset", default="gpu")
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--num-envs", type=int, default=16)
    args = parser.parse_args()
    cfg = trainer.resolve(
        trainer.TrainArgs(
            algo=args.algo or "sac", preset=args.preset, scene=args.scene,
            num_envs=args.num_envs, progress=False,
        )
    )  # fmt: skip
    program = f"{args.algo} training iteration" if args.algo else "auto-reset env step"
    print(hardware(f"scene {args.scene}", program, f"{args.num_envs} envs"))
    hlo = iteration_hlo(cfg) if args.algo else env_step_hlo(cfg, args.num_envs)
    rows = census(hlo)
    print("| loop (JAX operation) | known trip count |\n|---|---|")
    for name, count in rows:
        print(f"| `{name}` | {count} |")
    unknown = sum(count == "unknown" for _, count in rows)
    print(f"\n{len(rows)} while loops, {unknown} with a trip count XLA does not know")


if __name__ == "__main__":
    main()
