"""The training driver behind train.py: config, run directory, loop, checkpoints, evaluation."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import json
import os
import pathlib
import threading
import time
from typing import Literal

import flax.serialization
import jax
import numpy as np
from tqdm import tqdm

import envs
from adasac_jax import parallel
from adasac_jax.algorithms import (
    ALGORITHMS,
    TRAIN_FIELDS,
    check_devices,
    family,
    make_algorithm,
    preset_values,
    switches,
)
from adasac_jax.checkpoint import Checkpointer, CheckpointError
from adasac_jax.evaluation import make_evaluator, summarise

EVAL_SEED_OFFSET = 1_000_003  # evaluation keys come from seeds no training run derives


class TrainingDiverged(RuntimeError):
    """A loss or parameter became NaN or Inf."""


@dataclasses.dataclass
class TrainArgs:
    """Train improved SAC, its ablations, PPO or Q-learning on an MJX navigation scene.

    Unset training fields take the preset's value (see adasac_jax/algorithms.py); a field of
    another algorithm (say --clip-eps with --algo sac) is an error.
    """

    algo: str = "improved_sac"
    """improved_sac, sac, sac_ar (adaptive reward only), sac_alr (adaptive learning rate only),
    ppo or qlearning."""
    scene: str = "dynamic"
    """static, dynamic, dense or empty."""
    preset: Literal["auto", "cpu", "paper", "gpu", "smoke"] = "auto"
    """auto picks gpu when JAX sees a GPU and cpu otherwise; paper is Table 1 of the paper;
    smoke runs in seconds (tests, trying the pipeline)."""
    seed: int = 0
    """Seed of the networks, the layouts and the exploration."""
    num_envs: int | None = None
    """Parallel envs stepped together."""
    total_episodes: int | None = None
    """Training budget in completed episodes (counted over all envs), as the paper counts."""
    total_env_steps: int | None = None
    """Training budget in env steps; with both budgets set, the first reached stops training."""
    steps_per_iteration: int | None = None
    """Batched env steps per iteration (one jitted call, one log line); PPO's rollout length."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of every network (the same torso for every algorithm)."""
    activation: str | None = None
    """Hidden-layer activation of every network: relu, swish (SiLU), tanh, elu."""
    gamma: float | None = None
    """Discount factor (the paper uses 0.95)."""
    batch_size: int | None = None
    """SAC, Q-learning: transitions per gradient update."""
    buffer_size: int | None = None
    """SAC, Q-learning: replay buffer capacity in transitions."""
    grad_updates_per_step: int | None = None
    """SAC, Q-learning: gradient updates after each batched env step."""
    learning_starts: int | None = None
    """SAC, Q-learning: random-action transitions stored before the first update."""
    tau: float | None = None
    """SAC, Q-learning: Polyak factor of the target networks."""
    actor_lr: float | None = None
    """SAC: initial policy learning rate eta_0."""
    critic_lr: float | None = None
    """SAC: learning rate of the twin critics."""
    alpha_lr: float | None = None
    """SAC: temperature learning rate (when the temperature is learned)."""
    init_alpha: float | None = None
    """SAC: initial (or, with learn_alpha off, fixed) temperature beta."""
    learn_alpha: bool | None = None
    """SAC: learn the temperature toward entropy -action_size; off keeps beta fixed."""
    learning_rate: float | None = None
    """PPO, Q-learning: Adam learning rate (the paper: 0.01 for Q-learning, 3e-4 for PPO)."""
    max_grad_norm: float | None = None
    """PPO, Q-learning: gradients are clipped to this global norm."""
    eps_start: float | None = None
    """Q-learning: exploration epsilon at the start."""
    eps_end: float | None = None
    """Q-learning: final epsilon (also the stochastic evaluation's epsilon)."""
    eps_decay_steps: int | None = None
    """Q-learning: env steps over which epsilon falls linearly to eps_end."""
    double_q: bool | None = None
    """Q-learning: double Q-learning target (off: the paper's max over the target network)."""
    num_minibatches: int | None = None
    """PPO: minibatches per epoch (num_envs * steps_per_iteration must divide by it)."""
    update_epochs: int | None = None
    """PPO: passes over each rollout."""
    gae_lambda: float | None = None
    """PPO: GAE lambda."""
    clip_eps: float | None = None
    """PPO: clipping range of the probability ratio (and of the value, if clip_value)."""
    vf_coef: float | None = None
    """PPO: weight of the value loss."""
    ent_coef: float | None = None
    """PPO: weight of the entropy bonus."""
    clip_value: bool | None = None
    """PPO: clip the value update around the rollout's values."""
    softplus_std: bool | None = None
    """PPO: policy standard deviation softplus(head) + 0.001, as Brax's PPO (off: exp(head))."""
    stats_before_update: bool | None = None
    """PPO: update the observation statistics from the rollout before the update, as Brax's
    PPO (off: after it)."""
    normalize_obs: bool = True
    """Normalise observations with running statistics."""
    obstacle_contacts: bool = False
    """Simulate the chassis's contact forces with walls and obstacles (envs.SceneConfig); a
    collision ends the episode either way. Runs made before 0.4 had them on."""
    lidar_frames: int | None = None
    """Lidar scans in the observation (envs.SceneConfig): 1 is the paper's single scan; from 2
    the scans of the control steps before it are appended, so the movers' motion is seen.
    Default: the preset's (2 in the SAC family's gpu preset, else 1)."""
    discrete_linear: tuple[float, ...] | None = None
    """Q-learning: linear commands of its discrete action set, in [-1, 1] (envs.SceneConfig;
    the set is every linear x angular pair). Default: the scene's, 0, 0.5, 1."""
    discrete_angular: tuple[float, ...] | None = None
    """Q-learning: angular commands of its discrete action set, in [-1, 1]. Default: the
    scene's, -1, -0.5, 0, 0.5, 1 (15 actions with the linear default)."""
    devices: int | None = None
    """Devices to split the envs, the replay buffer and each batch over (data parallelism;
    num_envs and batch_size must divide by it). Default: every device JAX sees."""
    coordinator_address: str | None = None
    """Multi-host: host:port of process 0 for jax.distributed (also taken from
    JAX_COORDINATOR_ADDRESS, or detected under SLURM / Open MPI)."""
    num_processes: int | None = None
    """Multi-host: number of processes (with --coordinator-address)."""
    process_id: int | None = None
    """Multi-host: this process's index (with --coordinator-address)."""
    eval_episodes: int = 100
    """Deterministic test episodes at the end, on fresh layouts never used in training."""
    checkpoint_every: int = 20
    """Iterations between checkpoints (one is always written at the end)."""
    checkpoint_buffer: bool = True
    """Keep the replay buffer in checkpoints (needed for an exact resume)."""
    out: str = "runs"
    """Parent folder of run directories."""
    name: str | None = None
    """Run directory name (default: <algo>_<scene>_s<seed>)."""
    resume: str | None = None
    """Run directory to continue from its latest checkpoint (its saved config is used)."""
    progress: bool = True
    """Show a progress bar."""


def resolve(args: TrainArgs) -> dict:
    """Preset values overridden by the flags that were set; validated, nothing written."""
    family(args.algo)
    envs.default_config(args.scene)
    preset = args.preset
    if preset == "auto":
        preset = "gpu" if jax.default_backend() == "gpu" else "cpu"
    cfg = preset_values(preset, args.algo)
    for key in TRAIN_FIELDS:
        value = getattr(args, key)
        if value is None:
            continue
        if key not in cfg:
            raise not_applicable(key, args.algo)
        cfg[key] = value
    cfg.update(discrete_grid(args))
    cfg.update(
        algo=args.algo,
        scene=args.scene,
        preset=preset,
        seed=args.seed,
        normalize_obs=args.normalize_obs,
        obstacle_contacts=args.obstacle_contacts,
        eval_episodes=args.eval_episodes,
        checkpoint_every=args.checkpoint_every,
        checkpoint_buffer=args.checkpoint_buffer,
        devices=jax.device_count() if args.devices is None else args.devices,
    )
    cfg["hidden"] = tuple(cfg["hidden"])
    validate(cfg)
    check_available_devices(cfg)
    return cfg


def not_applicable(key: str, algo: str) -> ValueError:
    """The error for a train.py flag that algorithm `algo` does not take."""
    return ValueError(f"--{key.replace('_', '-')} does not apply to algorithm {algo!r}")


def discrete_grid(args: TrainArgs) -> dict:
    """The discrete action set's commands: the flags where set (Q-learning's alone), else the
    scene's, so that every run's config.json names the set it used."""
    scene = envs.default_config(args.scene)
    grid = {}
    for key in DISCRETE_FIELDS:
        value = getattr(args, key)
        if value is not None and family(args.algo) != "qlearning":
            raise not_applicable(key, args.algo)
        try:
            grid[key] = tuple(float(v) for v in (getattr(scene, key) if value is None else value))
        except (TypeError, ValueError):
            raise ValueError(f"{key} must be a tuple of numbers, got {value!r}") from None
    return grid


def check_available_devices(cfg: dict) -> None:
    if cfg["devices"] > jax.device_count():
        raise ValueError(
            f"devices={cfg['devices']} but JAX sees {jax.device_count()} "
            f"{jax.default_backend()} device(s)"
        )


def validate(cfg: dict) -> None:
    if cfg["total_episodes"] is None and cfg["total_env_steps"] is None:
        raise ValueError("set a budget: total_episodes or total_env_steps")
    for key in ("total_episodes", "total_env_steps"):
        if cfg[key] is not None and cfg[key] < 1:
            raise ValueError(f"{key} must be positive, got {cfg[key]}")
    for key in ("eval_episodes", "checkpoint_every"):
        if cfg[key] < 1:
            raise ValueError(f"{key} must be positive, got {cfg[key]}")
    if cfg.get("algo") not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {cfg.get('algo')!r} in the run's config")
    check_devices(cfg["algo"], cfg, cfg["devices"])
    scene_config(cfg)


DISCRETE_FIELDS = ("discrete_linear", "discrete_angular")
"""The TrainArgs fields that set Q-learning's discrete action set."""

SCENE_FIELDS = ("obstacle_contacts", "lidar_frames", *DISCRETE_FIELDS)
"""The TrainArgs fields that are envs.SceneConfig fields."""


def scene_config(cfg: dict) -> envs.SceneConfig:
    scene = envs.default_config(cfg["scene"])
    weighting = "adaptive" if switches(cfg["algo"]).adaptive_reward else "fixed"
    return scene.replace(
        reward=dataclasses.replace(scene.reward, weighting=weighting),
        **{key: cfg[key] for key in SCENE_FIELDS},
    ).validate()


def read_config(run_dir: str | pathlib.Path) -> dict:
    """A run's saved config.json; CheckpointError if it is missing or corrupt."""
    path = pathlib.Path(run_dir) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{run_dir} is not a run directory (missing config.json)")
    try:
        cfg = json.loads(path.read_text())
        cfg["hidden"] = tuple(cfg["hidden"])
        cfg.setdefault("devices", 1)  # runs before data parallelism (0.3)
        cfg.setdefault("obstacle_contacts", True)  # runs before 0.4 simulated them
        cfg.setdefault("lidar_frames", 1)  # runs before 0.5 saw one scan
        cfg.setdefault("discrete_linear", (0.0, 0.5, 1.0))  # runs before 0.15: 15 actions
        cfg.setdefault("discrete_angular", (-1.0, -0.5, 0.0, 0.5, 1.0))
        for key in DISCRETE_FIELDS:
            cfg[key] = tuple(cfg[key])
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise CheckpointError(f"{path} is corrupt ({type(err).__name__}: {err})") from err
    return cfg


def policy_bytes(algo: str, params) -> bytes:
    """policy.msgpack: the algorithm's name and its policy parameters."""
    state = {"algo": algo, "params": flax.serialization.to_state_dict(params)}
    return flax.serialization.msgpack_serialize(state)


def load_policy_params(run_dir: str | pathlib.Path, cfg: dict, algo, checkpoint: int | None):
    """The policy parameters of a run: its final policy.msgpack, or those of checkpoint
    `checkpoint` (an iteration). Errors name the file and what did not match."""
    run_dir = pathlib.Path(run_dir)
    template = jax.eval_shape(algo.init, jax.random.PRNGKey(0))
    if checkpoint is None:
        path = run_dir / "policy.msgpack"
        if not path.exists():
            raise CheckpointError(f"{run_dir} has no final policy (missing {path.name}); "
                                  "pass --checkpoint ITERATION or finish the run")  # fmt: skip
        zeros = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template.policy_params)
        try:
            saved = flax.serialization.msgpack_restore(path.read_bytes())
            saved_algo = saved.get("algo", cfg["algo"])  # files before 0.2 hold params only
            params = flax.serialization.from_state_dict(zeros, saved.get("params", saved))
        except Exception as err:
            raise CheckpointError(
                f"{path} is corrupt or not a {cfg['algo']} policy of this config "
                f"({type(err).__name__})"
            ) from err
        if saved_algo != cfg["algo"]:
            raise CheckpointError(
                f"{path} holds a {saved_algo} policy but the run's config says {cfg['algo']}"
            )
        return params
    checkpointer = Checkpointer(run_dir, with_buffer=False)
    steps = checkpointer.all_steps()
    if checkpoint not in steps:
        raise CheckpointError(
            f"no checkpoint {checkpoint} in {checkpointer.directory} (have: "
            f"{', '.join(map(str, steps)) or 'none'})"
        )
    state = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template)
    state, _ = checkpointer.restore(state, step=checkpoint)
    checkpointer.close()
    return state.policy_params


def budget_reached(cfg: dict, counters) -> bool:
    episodes, steps = int(counters.episodes), int(counters.env_steps)
    if cfg["total_episodes"] is not None and episodes >= cfg["total_episodes"]:
        return True
    return cfg["total_env_steps"] is not None and steps >= cfg["total_env_steps"]


def _atomic_write(path: pathlib.Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _read_metrics(path: pathlib.Path, up_to_iteration: int) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line cut by a kill
            continue
        if row["iteration"] <= up_to_iteration:
            rows.append(row)
    return rows


def open_run(args: TrainArgs) -> tuple[pathlib.Path, dict, bool]:
    """Returns (run_dir, resolved config, resuming); creates the directory for a new run."""
    if args.resume is not None:
        run_dir = pathlib.Path(args.resume)
        if not (run_dir / "config.json").exists():
            raise CheckpointError(f"no run to resume at {run_dir} (missing config.json)")
        cfg = read_config(run_dir)
        for key in ("total_episodes", "total_env_steps"):  # a resume may extend the budget
            if getattr(args, key) is not None:
                cfg[key] = getattr(args, key)
        if args.devices is not None and args.devices != cfg["devices"]:
            raise ValueError(
                f"{run_dir} was trained on {cfg['devices']} device(s); resume it with "
                f"--devices {cfg['devices']}, not {args.devices}"
            )
        validate(cfg)
        check_available_devices(cfg)
        return run_dir, cfg, True
    cfg = resolve(args)
    run_dir = pathlib.Path(args.out) / (args.name or f"{cfg['algo']}_{cfg['scene']}_s{cfg['seed']}")
    if is_writer():
        if run_dir.exists():
            raise FileExistsError(
                f"run directory {run_dir} already exists; pass --resume {run_dir} or another --name"
            )
        run_dir.mkdir(parents=True)
        _atomic_write(run_dir / "config.json", json.dumps(cfg, indent=2).encode())
    parallel.sync_processes("run directory created")
    return run_dir, cfg, False


def is_writer() -> bool:
    """Only process 0 writes logs, the config and the final policy (orbax coordinates the
    checkpoints of every process itself)."""
    return jax.process_index() == 0


def train(args: TrainArgs) -> dict:
    """Runs (or resumes) training and the final evaluation; returns the final summary."""
    parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
    run_dir, cfg, resuming = open_run(args)
    writer = is_writer()
    scene = scene_config(cfg)
    algo, init, prefill, iterate = compiled_program(cfg)
    checkpointer = Checkpointer(run_dir, with_buffer=cfg["checkpoint_buffer"])
    metrics_path = run_dir / "metrics.jsonl"
    state = init(jax.random.PRNGKey(cfg["seed"]))
    wall_offset = 0.0
    if resuming and checkpointer.latest_step() is not None:
        state, had_buffer = checkpointer.restore(state)
        compiling = compile_ahead(iterate, state)
        if not had_buffer:  # refill a replay buffer that was not saved (identity for PPO)
            state = prefill(state)
        rows = _read_metrics(metrics_path, int(state.counters.iteration))
        wall_offset = rows[-1]["wall_time"] if rows else 0.0
        if writer:
            _atomic_write(metrics_path, "".join(json.dumps(r) + "\n" for r in rows).encode())
    else:
        if writer:
            metrics_path.unlink(missing_ok=True)
        compiling = compile_ahead(iterate, state)
        state = prefill(state)
    iterate = compiling.result()
    host_params = jax.device_get(state.policy_params)  # the final evaluation's argument
    compile_evaluation(algo.policy, host_params, scene, cfg["eval_episodes"], cfg["seed"])

    start = time.perf_counter() - wall_offset
    total = cfg["total_env_steps"] or cfg["total_episodes"]
    unit = "env_steps" if cfg["total_env_steps"] else "episodes"
    bar = tqdm(
        total=total, unit=unit.replace("_", " "), disable=not (args.progress and writer),
        smoothing=0.1,
    )  # fmt: skip
    bar.update(min(int(getattr(state.counters, unit)), total))
    with metrics_path.open("a") if writer else open(os.devnull, "w") as log:
        while not budget_reached(cfg, state.counters):
            before = int(state.counters.env_steps)
            tic = time.perf_counter()
            state, metrics = iterate(state)
            metrics = {k: np.asarray(v).item() for k, v in jax.device_get(metrics).items()}
            bad = [
                k.split("/", 1)[1] for k, v in metrics.items() if k.startswith("finite/") and not v
            ]
            if bad:
                raise TrainingDiverged(
                    f"non-finite {', '.join(bad)} at iteration {metrics['iteration']}; "
                    f"the last good checkpoint in {checkpointer.directory} is kept"
                )
            row = {k: v for k, v in metrics.items() if not k.startswith("finite/")}
            row["wall_time"] = time.perf_counter() - start
            row["env_steps_per_s"] = (row["env_steps"] - before) / (time.perf_counter() - tic)
            log.write(json.dumps(row) + "\n")
            log.flush()
            bar.update(min(int(row[unit]), total) - bar.n)
            bar.set_postfix(
                success=f"{row['episode/success']:.2f}",
                ret=f"{row['episode/return']:.1f}",
                sps=f"{row['env_steps_per_s']:.0f}",
                refresh=False,
            )
            if row["iteration"] % cfg["checkpoint_every"] == 0:
                checkpointer.save(row["iteration"], state)
    bar.close()
    iteration = int(state.counters.iteration)
    if checkpointer.latest_step() != iteration:
        checkpointer.save(iteration, state)
    checkpointer.close()
    params = jax.device_get(state.policy_params)  # replicated over devices: one host copy
    if writer:
        _atomic_write(run_dir / "policy.msgpack", policy_bytes(cfg["algo"], params))

    summary = evaluate_policy(algo.policy, params, scene, cfg["eval_episodes"], cfg["seed"])
    summary.update(
        env_steps=int(state.counters.env_steps),
        episodes=int(state.counters.episodes),
        iterations=iteration,
        wall_time=time.perf_counter() - start,
    )
    if writer:
        _atomic_write(run_dir / "final.json", json.dumps(summary, indent=2).encode())
    return summary


_NOT_IN_PROGRAM = ("total_episodes", "total_env_steps", "eval_episodes", "checkpoint_every",
                   "checkpoint_buffer", "seed", "preset")  # fmt: skip


def _program_key(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if k not in _NOT_IN_PROGRAM}


def compiled_program(cfg: dict):
    """(algorithm, jitted init, prefill, train_iteration) of a resolved config: what train()
    runs, cached per program (configs differing only in budgets or seed share it)."""
    return _compiled(json.dumps(_program_key(cfg), sort_keys=True))


PROGRAMS_KEPT = 8  # training programs (and their executables) a process keeps compiled


@functools.lru_cache(maxsize=PROGRAMS_KEPT)
def _compiled(program_key: str):
    """The jitted functions of one training program, shared by runs of the same config in a
    process (a resumed run or a notebook's second run does not compile again)."""
    cfg = json.loads(program_key)
    cfg["hidden"] = tuple(cfg["hidden"])
    env = envs.AutoReset(envs.NavEnv(scene_config(cfg)))
    devices = cfg.get("devices", 1)
    algo = make_algorithm(cfg["algo"], cfg, env, parallel.Shards(count=devices))
    functions = (algo.init, algo.prefill, algo.train_iteration)
    if devices > 1:
        functions = parallel.data_parallel(algo, parallel.make_mesh(devices))
    init, prefill, iterate = functions
    # A fresh state committed to its device, as one restored from a checkpoint is: the
    # iteration then lowers to the same program either way, so a resume in a new process
    # loads it from the persistent compile cache (before 0.15.4 it compiled it again)
    committed = None if devices > 1 else jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return (
        algo, jax.jit(init, out_shardings=committed), jax.jit(prefill, donate_argnums=0),
        jax.jit(iterate, donate_argnums=0),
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
def _compiled_evaluator(policy, scene: envs.SceneConfig, episodes: int, deterministic: bool):
    return jax.jit(make_evaluator(envs.NavEnv(scene), policy, episodes, deterministic))


def compile_evaluation(
    policy, params, scene: envs.SceneConfig, episodes: int, seed: int, deterministic: bool = True
) -> concurrent.futures.Future:
    """The evaluator of evaluate_policy(...) with these arguments, compiling on a thread (train()
    starts it with the first iteration, so that it compiles while training runs)."""
    evaluator = _compiled_evaluator(policy, scene, episodes, deterministic)
    return compile_ahead(evaluator, params, _evaluation_key(seed))


def _evaluation_key(seed: int) -> jax.Array:
    return jax.random.PRNGKey(seed + EVAL_SEED_OFFSET)


def evaluate_policy(
    policy, params, scene: envs.SceneConfig, episodes: int, seed: int, deterministic: bool = True
) -> dict:
    """`episodes` test episodes on fresh layouts from keys no training run derives."""
    evaluate = compile_evaluation(policy, params, scene, episodes, seed, deterministic).result()
    return {"eval": summarise(jax.device_get(evaluate(params, _evaluation_key(seed))))}
