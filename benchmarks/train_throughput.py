"""Training throughput: env steps and gradient updates per second, compile and prefill time,
peak device memory; ours beside Brax's own SAC trainer on the same env and settings.

    python benchmarks/train_throughput.py                          # improved_sac, sac; 1k/4k/16k
    python benchmarks/train_throughput.py --num-envs 1024 --brax   # plus brax.training SAC

Each row trains with the `gpu` preset (overridable below) for `--iterations` timed iterations
after a warm-up iteration. Brax rows run `brax.training.agents.sac.train` on our NavEnv with
the same num_envs, batch size, gradient updates per env step, network and replay sizes; Brax
0.14 calls `jax.device_put_replicated`, which current JAX removed, so this script (not the
library) restores it as `jax.device_put` of the value stacked once per device. Prints a
Markdown table with the device named. Brax's own wrappers (episode counter, auto-reset to the
cached first state of each env) replace our AutoReset there, and its `done` is float32: the
FloatDone adapter below casts ours at the boundary.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs import base as brax_base

import envs
from adasac_jax import trainer
from adasac_jax.algorithms import preset_values


def peak_memory_gib() -> float:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use", math.nan) / 2**30


def bytes_per_transition(buffer) -> int:
    return sum(x.dtype.itemsize * int(np.prod(x.shape[1:])) for x in jax.tree.leaves(buffer.data))


def ours(algo: str, overrides: dict, iterations: int, scene: str) -> dict:
    args = trainer.TrainArgs(algo=algo, scene=scene, preset="gpu", progress=False, **overrides)
    cfg = trainer.resolve(args)
    key = json.dumps(trainer._program_key(cfg), sort_keys=True)
    tic = time.perf_counter()
    algo_fns, init, prefill, iterate = trainer._compiled(key)
    state = jax.block_until_ready(prefill(init(jax.random.PRNGKey(0))))
    prefill_s = time.perf_counter() - tic
    tic = time.perf_counter()
    state, _ = jax.block_until_ready(iterate(state))
    first_s = time.perf_counter() - tic
    steps0, grads0 = int(state.counters.env_steps), int(state.counters.grad_steps)
    tic = time.perf_counter()
    for _ in range(iterations):
        state, metrics = iterate(state)
    jax.block_until_ready(state)
    wall = time.perf_counter() - tic
    buffer = getattr(state, "buffer", None)
    return {
        "trainer": f"ours: {algo}",
        "num_envs": cfg["num_envs"],
        "batch": cfg.get("batch_size", "-"),
        "updates/step": cfg.get("grad_updates_per_step", "-"),
        "compile+prefill s": prefill_s,
        "first iteration s": first_s,
        "env steps/s": (int(state.counters.env_steps) - steps0) / wall,
        "updates/s": (int(state.counters.grad_steps) - grads0) / wall,
        "peak GiB": peak_memory_gib(),
        "bytes/transition": bytes_per_transition(buffer) if buffer is not None else "-",
    }


def _restore_device_put_replicated() -> None:
    """Brax 0.14 needs jax.device_put_replicated (removed from JAX): stack and place."""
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


def brax_sac(overrides: dict, env_steps: int, scene: str) -> dict:
    _restore_device_put_replicated()
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    cfg = {**preset_values("gpu", "sac"), **overrides}
    env = FloatDone(envs.make(scene))
    marks = []

    def progress(steps, metrics):
        marks.append((time.perf_counter(), steps, metrics.get("training/sps", math.nan)))

    tic = time.perf_counter()
    sac.train(
        environment=env,
        num_timesteps=env_steps,
        episode_length=env.cfg.episode_length,
        num_envs=cfg["num_envs"],
        num_eval_envs=128,
        learning_rate=cfg["critic_lr"],
        discounting=cfg["gamma"],
        batch_size=cfg["batch_size"],
        num_evals=3,
        normalize_observations=True,
        tau=cfg["tau"],
        min_replay_size=cfg["learning_starts"],
        max_replay_size=cfg["buffer_size"],
        grad_updates_per_step=cfg["grad_updates_per_step"],
        network_factory=functools.partial(
            sac_networks.make_sac_networks, hidden_layer_sizes=tuple(cfg["hidden"])
        ),
        progress_fn=progress,
        seed=0,
    )
    # progress runs after the first eval (so marks[0] ends compile and prefill) and after each
    # training epoch's eval; Brax's own training/sps times the training epoch alone
    sps = marks[-1][2]
    return {
        "trainer": "brax.training SAC",
        "num_envs": cfg["num_envs"],
        "batch": cfg["batch_size"],
        "updates/step": cfg["grad_updates_per_step"],
        "compile+prefill s": marks[0][0] - tic,
        "first iteration s": math.nan,
        "env steps/s": sps,
        "updates/s": sps / cfg["num_envs"] * cfg["grad_updates_per_step"],
        "peak GiB": peak_memory_gib(),
        "bytes/transition": "-",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["improved_sac", "sac"])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096, 16384])
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--grad-updates-per-step", type=int, default=None)
    parser.add_argument("--steps-per-iteration", type=int, default=None)
    parser.add_argument("--hidden", type=int, nargs="+", default=None)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--brax", action="store_true", help="also run Brax's SAC trainer")
    parser.add_argument("--brax-env-steps", type=int, default=2_000_000)
    args = parser.parse_args()
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}, host: "
          f"{platform.processor() or platform.machine()}, jax {jax.__version__}, "
          f"scene {args.scene}, preset gpu")  # fmt: skip
    columns = ["trainer", "num_envs", "batch", "updates/step", "compile+prefill s",
               "first iteration s", "env steps/s", "updates/s", "peak GiB",
               "bytes/transition"]  # fmt: skip
    print("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns), flush=True)
    for num_envs in args.num_envs:
        overrides = {"num_envs": num_envs}
        for name in ("batch_size", "grad_updates_per_step", "steps_per_iteration"):
            if getattr(args, name) is not None:
                overrides[name] = getattr(args, name)
        if args.hidden:
            overrides["hidden"] = tuple(args.hidden)
        overrides.setdefault("learning_starts", max(num_envs, 10_000))
        overrides.setdefault("buffer_size", max(20 * num_envs, 200_000))
        rows = [ours(algo, overrides, args.iterations, args.scene) for algo in args.algos]
        if args.brax:
            rows.append(brax_sac(overrides, args.brax_env_steps, args.scene))
        for row in rows:
            cells = [f"{v:,.1f}" if isinstance(v, float) else str(v) for v in row.values()]
            print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
