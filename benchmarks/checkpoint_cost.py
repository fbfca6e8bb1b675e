"""What a larger replay buffer costs a checkpoint: save and restore time and bytes on disk of a
training state at several buffer capacities, with the same number of transitions written.

    python benchmarks/checkpoint_cost.py                              # cpu preset, 200k vs 1M
    python benchmarks/checkpoint_cost.py --capacities 200000 1000000 --filled 0 200000

The state is `train.py`'s (init of the resolved preset); its buffer rows up to `--filled`
transitions hold random values (as incompressible as real ones), the rest stay empty as in a
run that has not filled them. Each configuration is saved `--repeats` times with
`adasac_jax.checkpoint.Checkpointer`, then restored once.
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from common import hardware

from adasac_jax import trainer
from adasac_jax.checkpoint import Checkpointer


def filled_state(state, transitions: int, seed: int = 0):
    """`state` with its buffer's first rows, `transitions` in all, set to random values."""
    buffer = state.buffer
    rows = min(buffer.rows, transitions // buffer.envs)
    rng = np.random.default_rng(seed)

    def fill(x):
        x = np.array(x)
        x[:rows] = rng.standard_normal(x[:rows].shape).astype(x.dtype)
        return jnp.asarray(x)

    data = jax.tree.map(fill, buffer.data)
    return state.replace(buffer=buffer.replace(data=data, size=jnp.asarray(rows, jnp.int32)))


def measure(cfg: dict, transitions: int, repeats: int) -> dict:
    _, init, _, _ = trainer.compiled_program(cfg)
    state = filled_state(jax.block_until_ready(init(jax.random.PRNGKey(0))), transitions)
    directory = pathlib.Path(tempfile.mkdtemp(prefix="checkpoint_cost_"))
    try:
        checkpointer = Checkpointer(directory, max_to_keep=1)
        saves = []
        for step in range(repeats):
            start = time.perf_counter()
            checkpointer.save(step, state)
            saves.append(time.perf_counter() - start)
        start = time.perf_counter()
        checkpointer.restore(state)
        restore = time.perf_counter() - start
        files = (directory / "checkpoints" / str(repeats - 1)).rglob("*")
        size = sum(f.stat().st_size for f in files if f.is_file())
        checkpointer.close()
    finally:
        shutil.rmtree(directory)
    return dict(save=saves, restore=restore, mb=size / 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", default="improved_sac")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--capacities", type=int, nargs="+", default=[200_000, 1_000_000])
    parser.add_argument("--filled", type=int, nargs="+", default=[0, 200_000],
                        help="transitions written before the save")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(hardware(f"preset {args.preset}"))
    print("| buffer capacity | transitions written | save s (each) | restore s | MB on disk |")
    print("|---|---|---|---|---|")
    for capacity in args.capacities:
        cfg = trainer.resolve(
            trainer.TrainArgs(algo=args.algo, preset=args.preset, buffer_size=capacity)
        )
        for transitions in args.filled:
            if transitions > capacity:
                continue
            r = measure(cfg, transitions, args.repeats)
            saves = ", ".join(f"{s:.2f}" for s in r["save"])
            print(f"| {capacity:,} | {transitions:,} | {saves} | {r['restore']:.2f} | "
                  f"{r['mb']:.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
