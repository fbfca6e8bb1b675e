"""The compiled programs of a run, kept per process: the training program of a config (one
seed, or several as a batch axis), the evaluator of a scene, and compilation on threads
(`compile_ahead`) so that the compiler overlaps what the caller does next."""

from __future__ import annotations

import concurrent.futures
import functools
import json
import threading

import jax
import numpy as np

import envs
from adasac_jax import layouts, parallel, seeds
from adasac_jax.algorithms import make_algorithm
from adasac_jax.config import SAME_IN_A_GROUP, scene_config
from adasac_jax.evaluation import make_evaluator, summarise


def take_seed(state, i: int, n: int):
    """Seed i's state of a program of n seeds (the state itself when n is 1)."""
    return state if n == 1 else seeds.take(state, i)


def put_seed(state, i: int, n: int, seed_state):
    return seed_state if n == 1 else seeds.put(state, i, seed_state)


def evaluate_seeds(policy, params, scene, keys, deterministic: bool, n: int) -> dict:
    """Per-episode results of one (n = 1) or n seeds' policies on the episodes of `keys`,
    the seeds one after another through the one-seed evaluator (one compile; the episodes of
    a seed are batched already). With n > 1 every array has a leading seed axis."""
    evaluator = evaluator_program(policy, scene, keys.shape[0], deterministic)
    evaluate = compile_ahead(evaluator, take_seed(params, 0, n), keys).result()
    per_seed = [jax.device_get(evaluate(take_seed(params, i, n), keys)) for i in range(n)]
    if n == 1:
        return per_seed[0]
    return {k: np.stack([r[k] for r in per_seed]) for k in per_seed[0]}


NOT_IN_PROGRAM = ("total_episodes", "total_env_steps", "checkpoint_every", "keep_checkpoints",
                   "seed", "preset", "resume_changes", *SAME_IN_A_GROUP)  # fmt: skip


def program_key(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if k not in NOT_IN_PROGRAM}


def compiled_program(cfg: dict):
    """(algorithm, jitted init, prefill, train_iteration) of a resolved config: what train()
    runs, cached per program (configs differing only in budgets or seed share it)."""
    return _compiled(json.dumps(program_key(cfg), sort_keys=True))


PROGRAMS_KEPT = 8  # training programs (and their executables) a process keeps compiled


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _compiled(program_key: str):
    """The jitted functions of one training program, shared by runs of the same config in a
    process (a resumed run or a notebook's second run does not compile again)."""
    cfg = json.loads(program_key)
    cfg["hidden"] = tuple(cfg["hidden"])
    devices = cfg.get("devices", 1)
    env = envs.AutoReset(envs.NavEnv(scene_config(cfg), batch_size=cfg["num_envs"] // devices))
    algo = make_algorithm(cfg["algo"], cfg, env, parallel.Shards(count=devices))
    functions = (algo.init, algo.prefill, algo.train_iteration)
    if devices > 1:
        functions = parallel.data_parallel(algo, parallel.make_mesh(devices))
    init, prefill, iterate = functions
    # A fresh state committed to its device, as one restored from a checkpoint is: the
    # iteration then lowers to the same program either way, so a resume in a new process
    # loads it from the persistent compile cache instead of compiling it again
    committed = None if devices > 1 else jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return (
        algo, jax.jit(init, out_shardings=committed), jax.jit(prefill, donate_argnums=0),
        jax.jit(iterate, donate_argnums=0),
    )  # fmt: skip


def seed_program(cfg: dict, num_seeds: int):
    """(algorithm, init(keys), prefill(state, fresh), iterate(state, active)) of `num_seeds`
    seeds of one program, jitted: with one seed compiled_program's functions (prefill's mask
    unused, iterate(state) without one), with several the same functions vmapped over a
    leading seed axis. `fresh` (bool per seed)
    picks the seeds prefill fills; `active` the seeds an iteration advances: the others keep
    their state (no env step, no update, no counter moves)."""
    return _seed_program(json.dumps(program_key(cfg), sort_keys=True), num_seeds)


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _seed_program(program_key: str, num_seeds: int):
    algo, init, prefill, iterate = _compiled(program_key)
    if num_seeds == 1:
        return algo, init, lambda state, fresh: prefill(state), iterate

    batch = seeds.batch_seeds(algo)
    committed = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return (
        algo, jax.jit(batch.init, out_shardings=committed),
        jax.jit(batch.prefill, donate_argnums=0), jax.jit(batch.train_iteration, donate_argnums=0),
    )  # fmt: skip


_EXECUTABLES: dict = {}


_EXECUTABLES_LOCK = threading.RLock()  # a done callback may run on the compile thread


_COMPILER = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="compile")


def compile_ahead(jitted, *args) -> concurrent.futures.Future:
    """`jitted` lowered for `args` now and compiled on a thread, so that what the caller does
    next (prefill: its own compile and run) overlaps the compile (XLA releases the GIL while
    it compiles). The future's executable is kept per function and argument signature, so a
    second run in the process (a resume, a notebook) does not compile again. A compile that
    failed is not kept: the next call compiles again."""
    leaves, tree = jax.tree.flatten(args)
    key = (jitted, tree, tuple((jax.typeof(x), getattr(x, "sharding", None)) for x in leaves))
    with _EXECUTABLES_LOCK:
        future = _EXECUTABLES.get(key)
        if future is None:
            if len(_EXECUTABLES) >= PROGRAMS_KEPT:
                del _EXECUTABLES[next(iter(_EXECUTABLES))]
            future = _EXECUTABLES[key] = _COMPILER.submit(jitted.lower(*args).compile)
            future.add_done_callback(lambda done: done.exception() and _forget(key, done))
    return future


def _forget(key, future) -> None:
    with _EXECUTABLES_LOCK:
        if _EXECUTABLES.get(key) is future:
            del _EXECUTABLES[key]


@functools.lru_cache(maxsize=8)
def evaluator_program(policy, scene: envs.SceneConfig, episodes: int, deterministic: bool):
    env = envs.NavEnv(scene, batch_size=episodes)
    return jax.jit(make_evaluator(env, policy, episodes, deterministic))


def compile_evaluation(
    policy, params, scene: envs.SceneConfig, episodes: int, split: str = "test",
    deterministic: bool = True,
) -> concurrent.futures.Future:  # fmt: skip
    """The evaluator of evaluate_policy(...) with these arguments, compiling on a thread."""
    evaluator = evaluator_program(policy, scene, episodes, deterministic)
    return compile_ahead(evaluator, params, layouts.episode_keys(split, episodes))


def evaluate_policy(
    policy, params, scene: envs.SceneConfig, episodes: int, split: str = "test",
    deterministic: bool = True,
) -> dict:  # fmt: skip
    """`episodes` episodes of the layout set `split` (adasac_jax/layouts.py): the summary
    under "eval" and the per-episode values under "episodes"."""
    evaluate = compile_evaluation(policy, params, scene, episodes, split, deterministic).result()
    result = jax.device_get(evaluate(params, layouts.episode_keys(split, episodes)))
    return {"eval": summarise(result), "episodes": {k: np.asarray(v) for k, v in result.items()}}


def forget_compiled() -> None:
    """Drops every program and executable this process keeps (a benchmark's cold start)."""
    _compiled.cache_clear()
    _seed_program.cache_clear()
    evaluator_program.cache_clear()
    with _EXECUTABLES_LOCK:
        _EXECUTABLES.clear()
