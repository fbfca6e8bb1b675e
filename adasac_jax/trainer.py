"""The training driver behind train.py: config, run directory, loop, checkpoints, evaluation."""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import json
import math
import os
import pathlib
import signal
import sys
import threading
import time
from typing import Literal

import flax.serialization
import jax
import numpy as np
from tqdm import tqdm

import adasac_jax
import envs
from adasac_jax import layouts, parallel, seeds
from adasac_jax.algorithms import (
    ALGORITHMS,
    PRESETS,
    TRAIN_FIELDS,
    check_devices,
    family,
    make_algorithm,
    preset_values,
    switches,
)
from adasac_jax.checkpoint import Checkpointer, CheckpointError, WriteError, describe
from adasac_jax.evaluation import make_evaluator, summarise
from adasac_jax.metrics import read_metrics
from adasac_jax.report import hardware
from envs.nav_env import OUTCOMES


class TrainingDiverged(RuntimeError):
    """A loss or parameter became NaN or Inf."""


class Interrupted(RuntimeError):
    """Training stopped on SIGINT or SIGTERM after checkpointing every seed."""


def strict(value):
    """`value` with every non-finite float replaced by None, for strict JSON (null)."""
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def json_text(value, indent: int | None = None) -> str:
    """Strict JSON (NaN and Inf written as null): every file train.py writes parses with
    `json.loads(..., parse_constant=...)` refusing NaN."""
    return json.dumps(strict(value), indent=indent, allow_nan=False)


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
    """Seed of the networks, the training layouts and the exploration (0 .. 2**31 - 1)."""
    seeds: tuple[str, ...] | None = None
    """Train several seeds in one program (the seed a batch axis): a range 0-9, or a list
    0 3 7 (mixed: 0-4 9). Each seed gets its own run directory <name>_s<seed>."""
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
    lr_mode: str | None = None
    """SAC with the adaptive rate (sac_alr, improved_sac): paper (eta_0 * L_cur / L_pre) or
    compounding (eta_{t-1} * L_cur / L_pre); docs/adaptive_lr.md."""
    lr_window: int | None = None
    """SAC with the adaptive rate: gradient updates per loss ratio (a multiple of
    grad_updates_per_step; 0: one iteration's updates)."""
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
    physics_impl: Literal["jax", "warp"] = "jax"
    """MJX back end of the physics step (envs.SceneConfig): jax, or warp (MuJoCo Warp; pip
    install -e ".[warp]"). No per-episode friction or mass with warp."""
    obstacle_contacts: bool = False
    """Simulate the chassis's contact forces with walls and obstacles (envs.SceneConfig); a
    collision ends the episode either way."""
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
    reward_weights: tuple[float, float, float] | None = None
    """Fixed reward weights (w1, w2, w3) of the distance, obstacle and smoothness terms
    (envs.RewardConfig; default the scene's 0.5, 0.3, 0.2). Only with fixed weighting."""
    sim2real: bool = False
    """Train under the sim-to-real mix envs.SIM2REAL (lidar noise, dropout and angular
    offset, one step of action latency, wheel-command noise, wheel friction and chassis mass
    drawn per episode; docs/sim2real.md). --scene-set changes single settings on top."""
    scene_set: tuple[str, ...] = ()
    """Sim-to-real settings as KEY=VALUE, for example lidar_dropout=0.1 or
    friction_range=0.7,1.3 (the keys of envs.SIM2REAL_FIELDS; docs/sim2real.md)."""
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
    """Deterministic episodes at the end on the held-out test layouts (adasac_jax/layouts.py)."""
    eval_every: int = 0
    """Iterations between evaluations on the validation layouts during training (0: none);
    logged in metrics.jsonl as validation/<metric>."""
    validation_episodes: int = 100
    """Episodes of each periodic validation evaluation."""
    validation_last: int = 3
    """final.json reports the mean of the last this-many validation evaluations."""
    robustness_scenes: tuple[str, ...] = ()
    """Also test the final policy on these scenes' test layouts (for example static dense)."""
    stochastic_eval: bool | None = None
    """Also test the final policy with sampled actions (default: on for PPO only)."""
    checkpoint_every: int = 20
    """Iterations between checkpoints (one is always written at the end)."""
    keep_checkpoints: int = 3
    """Checkpoints kept per run (the newest; older ones are deleted as new ones come)."""
    checkpoint_buffer: bool = True
    """Keep the replay buffer in checkpoints (needed for an exact resume)."""
    out: str = "runs"
    """Parent folder of run directories."""
    name: str | None = None
    """Run directory name (default: <algo>_<scene>_s<seed>)."""
    resume_from: int | None = None
    """With --resume of one run: continue from this checkpoint (an iteration) instead of the
    latest; the later checkpoints are moved aside (checkpoints/abandoned_<iteration>)."""
    resume: tuple[str, ...] | None = None
    """Run directories to continue from their latest checkpoints with their saved configs;
    several directories of one program (seeds) continue in one program. A resume may change
    the budgets, the learning rates, --checkpoint-every, --keep-checkpoints, --eval-episodes,
    --eval-every and --validation-episodes (each change recorded in config.json's
    resume_changes); any other setting is refused."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = False
    """Also write every metrics.jsonl scalar as TensorBoard events under RUN_DIR/tensorboard
    (x axis: env steps); `tensorboard --logdir runs` shows them."""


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
        physics_impl=args.physics_impl,
        obstacle_contacts=args.obstacle_contacts,
        reward_weights=None if args.reward_weights is None else tuple(args.reward_weights),
        scene_overrides={
            **(envs.SIM2REAL if args.sim2real else {}),
            **envs.parse_settings(args.scene_set),
        },
        eval_episodes=args.eval_episodes,
        eval_every=args.eval_every,
        validation_episodes=args.validation_episodes,
        validation_last=args.validation_last,
        robustness_scenes=tuple(args.robustness_scenes),
        stochastic_eval=(
            family(args.algo) == "ppo" if args.stochastic_eval is None else args.stochastic_eval
        ),
        checkpoint_every=args.checkpoint_every,
        checkpoint_buffer=args.checkpoint_buffer,
        keep_checkpoints=args.keep_checkpoints,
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
    for key in ("eval_episodes", "checkpoint_every", "validation_episodes", "validation_last",
                "keep_checkpoints"):  # fmt: skip
        if cfg[key] < 1:
            raise ValueError(f"{key} must be positive, got {cfg[key]}")
    if cfg["eval_every"] < 0:
        raise ValueError(f"eval_every must be 0 (off) or positive, got {cfg['eval_every']}")
    layouts.check_seed(cfg["seed"])
    for name in cfg["robustness_scenes"]:
        envs.default_config(name)
    if cfg.get("algo") not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {cfg.get('algo')!r} in the run's config")
    check_devices(cfg["algo"], cfg, cfg["devices"])
    scene_config(cfg)


DISCRETE_FIELDS = ("discrete_linear", "discrete_angular")
"""The TrainArgs fields that set Q-learning's discrete action set."""

SCENE_FIELDS = ("physics_impl", "obstacle_contacts", "lidar_frames", *DISCRETE_FIELDS)
"""The TrainArgs fields that are envs.SceneConfig fields."""


def scene_config(cfg: dict, scene_name: str | None = None) -> envs.SceneConfig:
    """The run's scene (or, with `scene_name`, another scene with the run's settings)."""
    scene = envs.default_config(scene_name or cfg["scene"])
    weighting = "adaptive" if switches(cfg["algo"]).adaptive_reward else "fixed"
    reward = dataclasses.replace(scene.reward, weighting=weighting)
    weights = cfg.get("reward_weights")
    if weights is not None:
        if weighting == "adaptive":
            raise ValueError(f"--reward-weights sets fixed weights; {cfg['algo']} adapts them")
        if len(weights) != 3:
            raise ValueError(f"reward_weights must be three numbers w1 w2 w3, got {weights!r}")
        reward = dataclasses.replace(reward, w1=weights[0], w2=weights[1], w3=weights[2])
    scene = scene.replace(reward=reward, **{key: cfg[key] for key in SCENE_FIELDS})
    return envs.with_settings(scene, cfg.get("scene_overrides") or {}).validate()


def read_config(run_dir: str | pathlib.Path) -> dict:
    """A run's saved config.json; CheckpointError if it is missing or corrupt."""
    path = pathlib.Path(run_dir) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{run_dir} is not a run directory (missing config.json)")
    try:
        cfg = json.loads(path.read_text())
        for key in ("algo", "scene", "preset"):  # what the other checks look up
            if not isinstance(cfg.get(key), str):
                raise CheckpointError(f"{path}: setting {key!r} must be a name, got "
                                      f"{cfg.get(key)!r}")  # fmt: skip
        family(cfg["algo"])
        cfg["hidden"] = tuple(cfg["hidden"])
        cfg.setdefault("devices", 1)  # runs before data parallelism (0.3)
        cfg.setdefault("obstacle_contacts", True)  # runs before 0.4 simulated them
        cfg.setdefault("lidar_frames", 1)  # runs before 0.5 saw one scan
        cfg.setdefault("discrete_linear", (0.0, 0.5, 1.0))  # runs before 0.15: 15 actions
        cfg.setdefault("discrete_angular", (-1.0, -0.5, 0.0, 0.5, 1.0))
        for key in DISCRETE_FIELDS:
            cfg[key] = tuple(cfg[key])
        migrate_config(cfg)
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is corrupt ({err})") from err
    except KeyError as err:
        raise CheckpointError(f"{path} lacks the setting {err.args[0]!r}") from err
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path} is corrupt ({type(err).__name__}: {err})") from err
    check_saved_types(cfg, path)
    return cfg


def check_saved_types(cfg: dict, path: pathlib.Path) -> None:
    """A CheckpointError naming the setting if a saved config lacks one its algorithm's preset
    has, or holds a value of another type (a string where a number belongs, say)."""
    if cfg["preset"] not in PRESETS:
        raise CheckpointError(f"{path}: unknown preset {cfg['preset']!r}")
    reference = {**preset_values(cfg["preset"], cfg["algo"]), **RUN_SETTINGS}
    for key, example in reference.items():
        if key not in cfg:
            raise CheckpointError(f"{path} lacks the setting {key!r}")
        value = cfg[key]
        if value is None and (example is None or key in ("total_episodes", "total_env_steps")):
            continue
        if not _same_kind(value, example):
            raise CheckpointError(f"{path}: setting {key!r} has the wrong type: {value!r} "
                                  f"(expected {_kind_name(example)})")  # fmt: skip


RUN_SETTINGS = dict(seed=0, normalize_obs=True, obstacle_contacts=False, eval_episodes=1,
                    eval_every=0, validation_episodes=1, validation_last=1,
                    robustness_scenes=(), stochastic_eval=False, checkpoint_every=1,
                    checkpoint_buffer=True, keep_checkpoints=1, devices=1,
                    discrete_linear=(0.0,), discrete_angular=(0.0,),
                    reward_weights=None, scene_overrides={})  # fmt: skip
"""Every saved setting beside the preset's, with an example of its type (None: any)."""


def _same_kind(value, example) -> bool:
    if example is None:  # an optional number or tuple (reward_weights, a budget)
        return isinstance(value, int | float | tuple | list) and not isinstance(value, bool)
    if isinstance(example, bool):
        return isinstance(value, bool)
    if isinstance(example, int):
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(example, float):
        return isinstance(value, int | float) and not isinstance(value, bool)
    if isinstance(example, tuple | list):
        return isinstance(value, tuple | list)
    return isinstance(value, type(example))


def _kind_name(example) -> str:
    if isinstance(example, bool):
        return "true or false"
    if isinstance(example, int):
        return "an integer"
    if isinstance(example, float):
        return "a number"
    if isinstance(example, tuple | list):
        return "a list"
    return "a string" if isinstance(example, str) else type(example).__name__


def migrate_config(cfg: dict) -> dict:
    """Fills the settings a run directory written before they existed lacks, with the values
    those runs used (in place; returns `cfg`)."""
    cfg.setdefault("reward_weights", None)
    if cfg["reward_weights"] is not None:
        cfg["reward_weights"] = tuple(cfg["reward_weights"])
    cfg.setdefault("eval_every", 0)
    cfg.setdefault("scene_overrides", {})
    cfg.setdefault("physics_impl", "jax")
    cfg.setdefault("keep_checkpoints", 3)
    cfg.setdefault("validation_episodes", 100)
    cfg.setdefault("validation_last", 3)
    cfg["robustness_scenes"] = tuple(cfg.get("robustness_scenes", ()))
    cfg.setdefault("stochastic_eval", family(cfg["algo"]) == "ppo")
    if family(cfg["algo"]) == "sac":
        cfg.setdefault("lr_mode", "paper")
        cfg.setdefault("lr_window", cfg["steps_per_iteration"] * cfg["grad_updates_per_step"])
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
    """Writes `path` whole or not at all (a temporary file, then a rename); WriteError, with
    the old file intact, if it cannot (a full disk, say)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise WriteError(f"cannot write {path} ({describe(err)}); the files written before "
                         "it are kept") from err  # fmt: skip


def parse_seeds(tokens: tuple[str, ...] | list[str]) -> list[int]:
    """Seeds from tokens such as ("0-9",) or ("0", "3", "7"); a ValueError names a bad one."""
    seeds = []
    for token in tokens:
        for part in str(token).replace(",", " ").split():
            try:
                if "-" in part.strip("-"):
                    low, high = (int(x) for x in part.split("-", 1))
                    if high < low:
                        raise ValueError
                    seeds.extend(range(low, high + 1))
                else:
                    seeds.append(int(part))
            except ValueError:
                raise ValueError(f"bad seed {part!r}: use a number or a range like 0-9") from None
    if not seeds:
        raise ValueError("no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed is given twice in {' '.join(map(str, tokens))}")
    for seed in seeds:
        layouts.check_seed(seed)
    return seeds


def run_name(args: TrainArgs, cfg: dict, several: bool) -> str:
    """A new run's directory name: --name (with _s<seed> for one of several seeds), else
    <algo>_<scene>_s<seed>."""
    if args.name is None:
        return f"{cfg['algo']}_{cfg['scene']}_s{cfg['seed']}"
    return f"{args.name}_s{cfg['seed']}" if several else args.name


RESUME_FLAGS = ("total_episodes", "total_env_steps", "actor_lr", "critic_lr", "alpha_lr",
                "learning_rate", "checkpoint_every", "keep_checkpoints", "eval_episodes",
                "eval_every", "validation_episodes")  # fmt: skip
"""Run settings a resume may change; each change is recorded in config.json's resume_changes
with the iteration it took effect. Learning rates are written into the restored optimiser
state (algorithm.set_learning_rates)."""

HOW_TO_RESUME = ("resume", "resume_from", "devices", "progress", "tensorboard",
                 "coordinator_address", "num_processes", "process_id")  # fmt: skip
"""Flags that say how to continue, not what the run is (--devices must match the run's)."""


def given_flags(args: TrainArgs, argv: list[str] | None = None) -> set[str]:
    """The TrainArgs fields set on the command line `argv` (--flag, --flag=value,
    --no-flag), or, without argv, those that differ from TrainArgs's defaults."""
    names = {f.name for f in dataclasses.fields(TrainArgs)}
    if argv is None:
        defaults = TrainArgs()
        return {n for n in names if getattr(args, n) != getattr(defaults, n)}
    given = set()
    for token in argv:
        if not token.startswith("--"):
            continue
        name = token[2:].split("=", 1)[0].replace("-", "_")
        if name not in names and name.startswith("no_") and name[3:] in names:
            name = name[3:]
        if name in names:
            given.add(name)
    return given


def check_resume_flags(given: set[str]) -> None:
    """A ValueError naming the first flag a resume cannot apply."""
    for name in sorted(given - set(RESUME_FLAGS) - set(HOW_TO_RESUME)):
        flag = "--" + name.replace("_", "-")
        allowed = ", ".join("--" + k.replace("_", "-") for k in RESUME_FLAGS)
        raise ValueError(f"{flag} cannot change on --resume: a run keeps the settings it was "
                         f"trained with (a resume may change {allowed}); start a new run "
                         "for another value")  # fmt: skip


def open_resume(run_dir: str | pathlib.Path, args: TrainArgs | None = None,
                given: set[str] | None = None) -> dict:  # fmt: skip
    """The saved config of a run to continue, with the RESUME_FLAGS of `args` that were
    given (`given`, default: those differing from TrainArgs's defaults) applied."""
    run_dir = pathlib.Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise CheckpointError(f"no run to resume at {run_dir} (missing config.json)")
    cfg = read_config(run_dir)
    if args is not None:
        given = given_flags(args) if given is None else given
        check_resume_flags(given)
        for key in RESUME_FLAGS:
            if key not in given:
                continue
            if key not in cfg:
                raise not_applicable(key, cfg["algo"])
            cfg[key] = getattr(args, key)
        if args.devices is not None and args.devices != cfg["devices"]:
            raise ValueError(
                f"{run_dir} was trained on {cfg['devices']} device(s); resume it with "
                f"--devices {cfg['devices']}, not {args.devices}"
            )
    validate(cfg)
    check_available_devices(cfg)
    return cfg


def resume_changes(saved: dict, cfg: dict) -> dict:
    """{setting: {"from": saved value, "to": new value}} for the RESUME_FLAGS `cfg` changes."""
    return {key: {"from": saved.get(key), "to": cfg[key]} for key in RESUME_FLAGS
            if key in cfg and saved.get(key) != cfg[key]}  # fmt: skip


def create_runs(out: str | pathlib.Path, cfgs: list[dict], names: list[str]) -> list:
    """Creates the run directories of new runs (config.json in each); refuses before creating
    any if one exists. Returns [(run_dir, cfg, resuming=False)]."""
    dirs = [pathlib.Path(out) / name for name in names]
    if is_writer():
        for run_dir in dirs:
            if run_dir.exists():
                raise FileExistsError(
                    f"run directory {run_dir} already exists; pass --resume {run_dir} or "
                    "another --name"
                )
        for run_dir, cfg in zip(dirs, cfgs, strict=True):
            try:
                run_dir.mkdir(parents=True)
                _atomic_write(run_dir / "config.json", json_text(cfg, indent=2).encode())
            except OSError as err:
                raise ValueError(f"cannot create run directory {run_dir}: {err.strerror}") from None
    parallel.sync_processes("run directory created")
    return [(run_dir, cfg, False) for run_dir, cfg in zip(dirs, cfgs, strict=True)]


def open_runs(args: TrainArgs, given: set[str] | None = None) -> list:
    """[(run_dir, resolved config, resuming)] of the runs `args` asks for: the directories
    of --resume (with the flags in `given` applied, see open_resume), or new ones (one per
    seed of --seeds, else --seed)."""
    if args.resume is not None:
        dirs = [args.resume] if isinstance(args.resume, str | pathlib.Path) else args.resume
        if not dirs:
            raise ValueError("--resume needs a run directory")
        runs = [(pathlib.Path(d), open_resume(d, args, given), True) for d in dirs]
        if args.resume_from is not None:
            if len(runs) != 1:
                raise ValueError("--resume-from takes one run directory")
            move_later_checkpoints_aside(runs[0][0], args.resume_from)
        return runs
    if args.resume_from is not None:
        raise ValueError("--resume-from needs --resume RUN_DIR")
    base = resolve(args)
    if args.seeds is None:
        return create_runs(args.out, [base], [run_name(args, base, False)])
    if args.seed != 0:
        raise ValueError(f"--seed {args.seed} and --seeds both given; use --seeds alone")
    seeds = parse_seeds(args.seeds)
    cfgs = [{**base, "seed": seed} for seed in seeds]
    return create_runs(args.out, cfgs, [run_name(args, c, len(seeds) > 1) for c in cfgs])


def is_writer() -> bool:
    """Only process 0 writes logs, the config and the final policy (orbax coordinates the
    checkpoints of every process itself)."""
    return jax.process_index() == 0


@dataclasses.dataclass
class RunOutcome:
    """How one seed of a training program ended: its summary, or why it stopped."""

    run_dir: pathlib.Path
    seed: int
    summary: dict | None
    error: str | None = None


def train(args: TrainArgs) -> dict:
    """Runs (or resumes) one seed's training and the final evaluation; returns the final
    summary. TrainingDiverged if a loss or parameter became non-finite."""
    if args.seeds is not None and len(parse_seeds(args.seeds)) > 1:
        raise ValueError("train() runs one seed; use train_runs() for several")
    if args.resume is not None and not isinstance(args.resume, str) and len(args.resume) > 1:
        raise ValueError("train() resumes one run; use train_runs() for several")
    (outcome,) = train_runs(args)
    if outcome.error is not None:
        raise TrainingDiverged(outcome.error)
    return outcome.summary


def train_runs(args: TrainArgs, given: set[str] | None = None) -> list[RunOutcome]:
    """Runs (or resumes) every run `args` asks for as one program (the seeds a batch axis);
    `given`: the flags set on the command line (given_flags), for a resume."""
    parallel.initialize_distributed(args.coordinator_address, args.num_processes, args.process_id)
    runs = open_runs(args, given)
    return train_group(runs, progress=args.progress, tensorboard=args.tensorboard)


SAME_IN_A_GROUP = ("eval_episodes", "eval_every", "validation_episodes", "validation_last",
                   "robustness_scenes", "stochastic_eval", "checkpoint_buffer")  # fmt: skip
"""Settings, beside the program's, that every seed of a multi-seed program shares."""


def check_group(runs: list[tuple[pathlib.Path, dict, bool]]) -> None:
    """A ValueError unless the runs can train as one program."""
    if not runs:
        raise ValueError("no runs to train")
    first_dir, first, _ = runs[0]
    for run_dir, cfg, _ in runs[1:]:
        if _program_key(cfg) != _program_key(first):
            differ = sorted(k for k in set(cfg) | set(first)
                            if k not in _NOT_IN_PROGRAM and cfg.get(k) != first.get(k))  # fmt: skip
            raise ValueError(f"{run_dir} and {first_dir} train different programs "
                             f"({', '.join(differ)} differ); train them separately")  # fmt: skip
        for key in SAME_IN_A_GROUP:
            if cfg[key] != first[key]:
                raise ValueError(f"{run_dir} and {first_dir} differ in {key}; train them "
                                 "separately")  # fmt: skip
    seeds = [cfg["seed"] for _, cfg, _ in runs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"a seed appears twice among {', '.join(map(str, seeds))}")
    if len(runs) > 1 and first["devices"] > 1:
        raise ValueError(f"several seeds train in one program on one device; pass --devices 1 "
                         f"(got devices={first['devices']})")  # fmt: skip
    if len(runs) > 1 and not first["checkpoint_buffer"]:
        raise ValueError("several seeds in one program need --checkpoint-buffer (a resume "
                         "cannot refill one seed's replay buffer alone)")  # fmt: skip


def restore_intact(checkpointer: Checkpointer, template):
    """The latest checkpoint that restores. A corrupt newer one is named in a warning and
    moved aside to checkpoints/corrupt_<iteration> (kept, out of the resume's way).
    CheckpointError when none restores (then nothing is moved)."""
    steps = sorted(checkpointer.all_steps(), reverse=True)
    errors = []
    for step in steps:
        try:
            restored = checkpointer.restore(template, step=step)
        except CheckpointError as err:
            errors.append(str(err))
            continue
        if errors:
            folder = checkpointer.directory
            for bad in steps[: len(errors)]:
                os.replace(folder / str(bad), folder / f"corrupt_{bad}")
            checkpointer.reload()
            print(f"warning: {'; '.join(errors)}; moved aside to corrupt_<iteration>; resuming "
                  f"from checkpoint {step}, the newest intact one",
                  file=sys.stderr, flush=True)  # fmt: skip
        return restored
    raise CheckpointError("; ".join(errors) or f"no checkpoint found in {checkpointer.directory}")


def move_later_checkpoints_aside(run_dir: pathlib.Path, iteration: int) -> None:
    """For --resume-from: checkpoints after `iteration` move to checkpoints/abandoned_<n>
    (kept, no longer seen by a resume); CheckpointError if `iteration` has none."""
    folder = run_dir / "checkpoints"
    steps = (
        sorted(int(p.name) for p in folder.glob("*") if p.name.isdigit()) if folder.is_dir() else []
    )
    if iteration not in steps:
        raise CheckpointError(f"no checkpoint {iteration} in {folder} (have: "
                              f"{', '.join(map(str, steps)) or 'none'})")  # fmt: skip
    for step in steps:
        if step > iteration:
            os.replace(folder / str(step), folder / f"abandoned_{step}")
            print(f"moved checkpoint {step} aside to {folder / f'abandoned_{step}'}",
                  file=sys.stderr, flush=True)  # fmt: skip


def _take(state, i: int, n: int):
    """Seed i's state of a program of n seeds (the state itself when n is 1)."""
    return state if n == 1 else seeds.take(state, i)


def _put(state, i: int, n: int, seed_state):
    return seed_state if n == 1 else seeds.put(state, i, seed_state)


def _seed_values(metrics: dict, i: int, n: int) -> dict:
    return {k: (np.asarray(v)[i] if n > 1 else np.asarray(v)).item() for k, v in metrics.items()}


def train_group(runs: list[tuple[pathlib.Path, dict, bool]], progress: bool = True,
                tensorboard: bool = False) -> list:  # fmt: skip
    """Trains the runs (new or resumed, one seed each) of one program together and evaluates
    them; returns a RunOutcome per run. With several seeds the whole training state has a
    leading seed axis: a seed whose budget is reached (or that diverged) is masked, taking
    no env step and no update, while the others go on. SIGINT or SIGTERM (from the start,
    compiling included) stops it after the iteration in flight: every seed is checkpointed
    and Interrupted raised."""
    stop = _StopRequests()
    try:
        return _train_group(runs, progress, stop, tensorboard)
    finally:
        stop.restore()


def _train_group(runs, progress: bool, stop, tensorboard: bool = False) -> list:
    began = time.perf_counter()
    check_group(runs)
    n = len(runs)
    writer = is_writer()
    cfg0 = runs[0][1]
    scene = scene_config(cfg0)
    if is_writer():
        seeds_text = f"{n} seeds" if n > 1 else "one seed"
        backend = jax.default_backend()
        hint = _COMPILE_HINT.get(backend, "1-2 min")
        print(f"compiling {cfg0['algo']} ({cfg0['preset']} preset, {seeds_text}) for {backend}: "
              f"about {hint} the first time, seconds once in the compile cache",
              file=sys.stderr, flush=True)  # fmt: skip
        if scene.sim2real_settings:
            on = ", ".join(f"{k}={v}" for k, v in scene.sim2real_settings.items())
            print(f"sim-to-real settings: {on}", file=sys.stderr, flush=True)
    algo, init, prefill, iterate = seed_program(cfg0, n)
    dirs = [run_dir for run_dir, _, _ in runs]
    cfgs = [cfg for _, cfg, _ in runs]
    checkpointers = [
        Checkpointer(d, max_to_keep=cfg["keep_checkpoints"], with_buffer=cfg0["checkpoint_buffer"])
        for d, cfg in zip(dirs, cfgs, strict=True)
    ]
    keys = [jax.random.PRNGKey(cfg["seed"]) for cfg in cfgs]
    state = init(keys[0] if n == 1 else jax.numpy.stack(keys))
    fresh = np.ones(n, bool)
    offsets = np.zeros(n)
    for i, (run_dir, _, resuming) in enumerate(runs):
        metrics_path = run_dir / "metrics.jsonl"
        rows = []
        if resuming and checkpointers[i].latest_step() is not None:
            seed_state, had_buffer = restore_intact(checkpointers[i], _take(state, i, n))
            changes = resume_changes(read_config(run_dir), cfgs[i])
            rates = {k: c["to"] for k, c in changes.items() if k in algo.learning_rates}
            seed_state = algo.set_learning_rates(seed_state, rates)
            state = _put(state, i, n, seed_state)
            fresh[i] = not had_buffer  # refill a replay buffer that was not saved (n == 1)
            iteration = int(seed_state.counters.iteration)
            if changes:
                record = {"iteration": iteration, **changes}
                cfgs[i]["resume_changes"] = [*cfgs[i].get("resume_changes", []), record]
                if writer:
                    _atomic_write(run_dir / "config.json", json_text(cfgs[i], indent=2).encode())
            if is_writer():
                changed = "".join(f"; {k} {c['from']} -> {c['to']}" for k, c in changes.items())
                print(f"resuming {run_dir} from iteration {iteration}{changed}", file=sys.stderr,
                      flush=True)  # fmt: skip
            rows = read_metrics(run_dir, int(seed_state.counters.iteration), missing_ok=True)
            offsets[i] = rows[-1]["wall_time"] if rows else 0.0
            if writer:
                _atomic_write(metrics_path, "".join(json_text(r) + "\n" for r in rows).encode())
        elif writer:
            metrics_path.unlink(missing_ok=True)

    def iteration_args(state, mask):  # one seed: compiled_program's iterate(state)
        return (state,) if n == 1 else (state, jax.numpy.asarray(mask))

    compiling = compile_ahead(iterate, *iteration_args(state, np.ones(n, bool)))
    if fresh.any():
        state = prefill(state, jax.numpy.asarray(fresh))
    iterate = compiling.result()
    # the evaluators compile on threads while training runs, for arguments of the keys'
    # types: no test key is drawn before training ends
    one_params = _take(state.policy_params, 0, n)
    counts = [cfg0["eval_episodes"]] + [cfg0["validation_episodes"]] * bool(cfg0["eval_every"])
    for count in counts:
        evaluator = _compiled_evaluator(algo.policy, scene, count, True)
        compile_ahead(evaluator, one_params, jax.numpy.zeros((count, 2), jax.numpy.uint32))

    every = cfg0["eval_every"]
    loop_began = time.perf_counter()
    start = loop_began - offsets
    unit = "env_steps" if cfg0["total_env_steps"] else "episodes"
    budgets = [cfg["total_env_steps"] or cfg["total_episodes"] for cfg in cfgs]

    def host_counters(state):  # every seed's counters in one transfer
        counters = jax.device_get(state.counters)
        return [_take(counters, i, n) for i in range(n)]

    host = host_counters(state)
    done = np.array([budget_reached(cfg, c) for cfg, c in zip(cfgs, host, strict=True)])
    diverged: list[str | None] = [None] * n
    bar = tqdm(
        total=sum(budgets), unit=unit.replace("_", " "), disable=not (progress and writer),
        smoothing=0.1,
    )  # fmt: skip
    count = [min(int(getattr(c, unit)), b) for c, b in zip(host, budgets, strict=True)]
    bar.update(sum(count))
    logs = [(d / "metrics.jsonl").open("a") if writer else open(os.devnull, "w") for d in dirs]
    boards = [TensorBoard(d, int(c.env_steps)) if tensorboard and writer else None
              for d, c in zip(dirs, host, strict=True)]  # fmt: skip
    last_rows: list[dict | None] = [None] * n  # each seed's latest row with finished episodes
    watch = LossWatch()
    try:
        while not all(done[i] or diverged[i] for i in range(n)) and not stop.requested:
            mask = np.array([not (done[i] or diverged[i]) for i in range(n)])
            before = [int(c.env_steps) for c in host]
            tic = time.perf_counter()
            state, metrics = iterate(*iteration_args(state, mask))
            metrics = jax.device_get(metrics)
            elapsed = time.perf_counter() - tic
            rows = {}
            for i in np.nonzero(mask)[0]:
                values = _seed_values(metrics, i, n)
                bad = [k.split("/", 1)[1] for k, v in values.items()
                       if k.startswith("finite/") and not v]  # fmt: skip
                if bad:
                    kept = checkpointers[i].latest_step()
                    lower = " ".join(f"--{k.replace('_', '-')} {cfgs[i][k] / 10:g}"
                                     for k in algo.learning_rates)  # fmt: skip
                    where = (
                        f"the last good checkpoint ({kept}) in {checkpointers[i].directory} is "
                        f"kept; continue from it with lower learning rates, for example "
                        f"python train.py --resume {dirs[i]} {lower}"
                        if kept is not None
                        else f"no checkpoint was written yet: remove {dirs[i]} to start again"
                    )
                    diverged[i] = (
                        f"non-finite {', '.join(bad)} at iteration {values['iteration']}; {where}"
                    )
                    if n == 1:
                        raise TrainingDiverged(diverged[i])
                    print(f"\nwarning: seed {cfgs[i]['seed']} stopped: {diverged[i]}",
                          file=sys.stderr, flush=True)  # fmt: skip
                    if writer:
                        _atomic_write(dirs[i] / "diverged.json",
                                      json_text({"error": diverged[i]}).encode())  # fmt: skip
                    continue
                row = {k: v for k, v in values.items() if not k.startswith("finite/")}
                row["wall_time"] = time.perf_counter() - start[i]
                row["env_steps_per_s"] = (row["env_steps"] - before[i]) / elapsed
                rows[i] = row
                for message in watch.check(cfgs[i]["seed"], row):
                    print(f"\n{message}", file=sys.stderr, flush=True)
            if every and any(r["iteration"] % every == 0 for r in rows.values()):
                result = evaluate_seeds(algo.policy, state.policy_params, scene,
                                        _keys("validation", cfg0), True, n)  # fmt: skip
                for i, row in rows.items():
                    if row["iteration"] % every == 0:
                        row.update(validation_row({k: _take(v, i, n) for k, v in result.items()}))
            host = host_counters(state)
            for i, row in rows.items():
                try:
                    logs[i].write(json_text(row) + "\n")
                    logs[i].flush()
                    if boards[i] is not None:
                        boards[i].write(row)
                except OSError as err:
                    raise WriteError(
                        f"cannot write {dirs[i] / 'metrics.jsonl'} "
                        f"({describe(err)}); the checkpoints are kept"
                    ) from err
                if row.get("episodes_finished"):
                    last_rows[i] = row
                done[i] = budget_reached(cfgs[i], host[i])
                if row["iteration"] % cfgs[i]["checkpoint_every"] == 0:
                    checkpointers[i].save(row["iteration"], _take(state, i, n))
            new_count = [min(int(getattr(c, unit)), b) for c, b in zip(host, budgets, strict=True)]
            bar.update(sum(new_count) - sum(count))
            count = new_count
            bar.set_postfix(
                success=_mean_text([r and r["episode/success"] for r in last_rows], 2),
                ret=_mean_text([r and r["episode/return"] for r in last_rows], 1),
                sps=f"{sum(r['env_steps_per_s'] for r in rows.values()):.0f}",
                refresh=False,
            )
    finally:
        stop.restore()
        bar.close()
        for log in [*logs, *(b for b in boards if b is not None)]:
            with contextlib.suppress(OSError):  # a full disk: WriteError already says so
                log.close()
    if stop.requested:  # checkpoint every seed where it stands, then say how to continue
        for i in range(n):
            iteration = int(host[i].iteration)
            if diverged[i] is None and iteration and checkpointers[i].latest_step() != iteration:
                checkpointers[i].save(iteration, _take(state, i, n))
            checkpointers[i].close()
        where = ", ".join(sorted({str(int(h.iteration)) for h in host}))
        raise Interrupted(
            f"stopped at iteration {where} ({stop.requested}); continue with "
            f"python train.py --resume {' '.join(map(str, dirs))}"
        )
    outcomes = []
    finished = [i for i in range(n) if diverged[i] is None]
    for i in range(n):
        if diverged[i] is None:
            iteration = int(host[i].iteration)
            if checkpointers[i].latest_step() != iteration:
                checkpointers[i].save(iteration, _take(state, i, n))
        checkpointers[i].close()
    params = jax.device_get(state.policy_params)  # replicated over devices: one host copy
    if writer:
        for i in finished:
            policy = _take(params, i, n)
            _atomic_write(dirs[i] / "policy.msgpack", policy_bytes(cfgs[i]["algo"], policy))
    tests_began = time.perf_counter()
    tests = final_tests(algo.policy, params, cfg0, n)
    ended = time.perf_counter()
    timings = {
        "compile_and_prefill_s": loop_began - began,
        "training_s": tests_began - loop_began,
        "final_tests_s": ended - tests_began,
        "total_s": ended - began,
    }
    trained_on = hardware()
    for i in range(n):
        if diverged[i] is not None:
            outcomes.append(RunOutcome(dirs[i], cfgs[i]["seed"], None, diverged[i]))
            continue
        summary, episodes = {}, {}
        for name, result in tests.items():
            seed_episodes = {k: _take(v, i, n) for k, v in result.items()}
            summary[name] = summarise(seed_episodes)
            episodes[name] = {k: np.asarray(v).round(5).tolist() for k, v in seed_episodes.items()}
        rows = read_metrics(dirs[i], int(host[i].iteration), missing_ok=True)
        summary.update(
            validation=last_validations(rows, cfg0["validation_last"]),
            env_steps=int(host[i].env_steps),
            episodes=int(host[i].episodes),
            iterations=int(host[i].iteration),
            grad_steps=int(host[i].grad_steps),
            wall_time=time.perf_counter() - start[i],
            timings=timings,
            seeds_in_program=n,
            version=adasac_jax.__version__,
            commit=source_commit(),
            hardware=trained_on,
        )
        if writer:
            _atomic_write(dirs[i] / "test_episodes.json", json_text(episodes).encode())
            _atomic_write(dirs[i] / "final.json", json_text(summary, indent=2).encode())
        outcomes.append(RunOutcome(dirs[i], cfgs[i]["seed"], summary))
    return outcomes


_COMPILE_HINT = {"cpu": "1-3 min on 2 cores", "gpu": "30-60 s"}
"""Roughly how long a first compile of a training program and its evaluator takes."""


class TensorBoard:
    """TensorBoard events of one run's metrics rows (tensorboardX, a dependency of brax).
    On a resume, events past the checkpoint it continues from are dropped (purge_step)."""

    def __init__(self, run_dir: pathlib.Path, env_steps: int):
        from tensorboardX import SummaryWriter

        self._writer = SummaryWriter(str(run_dir / "tensorboard"), purge_step=env_steps or None)

    def write(self, row: dict) -> None:
        step = int(row["env_steps"])
        for key, value in row.items():
            if key != "env_steps" and isinstance(value, int | float) and math.isfinite(value):
                self._writer.add_scalar(key, value, global_step=step)
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


class LossWatch:
    """Warns once per seed and loss when a loss grows past `factor` times its first logged
    magnitude (a critic loss of 1e24 trains on with finite numbers, yet is diverging)."""

    def __init__(self, factor: float = 1e6):
        self.factor = factor
        self.first: dict[tuple[int, str], float] = {}
        self.warned: set[tuple[int, str]] = set()

    def check(self, seed: int, row: dict) -> list[str]:
        messages = []
        for key, value in row.items():
            if not key.startswith("loss/") or value is None or not np.isfinite(value):
                continue
            first = self.first.setdefault((seed, key), max(abs(value), 1e-3))
            if abs(value) > self.factor * first and (seed, key) not in self.warned:
                self.warned.add((seed, key))
                messages.append(
                    f"warning: seed {seed}: {key} = {value:.3g} at iteration {row['iteration']}, "
                    f"over {self.factor:.0e} times its first value ({first:.3g}): training is "
                    "probably diverging (a lower learning rate?)"
                )
        return messages


class _StopRequests:
    """SIGINT and SIGTERM (Ctrl-C, a scheduler's stop) ask the loop to stop after the
    iteration in flight; a second one stops at once. Only the main thread can take signals:
    elsewhere this does nothing."""

    def __init__(self):
        self.requested: str | None = None
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        if self.requested is not None:
            self.restore()
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name
        print(f"\n{self.requested}: stopping after this iteration (again to stop at once)",
              file=sys.stderr, flush=True)  # fmt: skip

    def restore(self):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


def _mean_text(values: list, digits: int) -> str:
    """The mean of the finite values, or nan (the bar's text for seeds' latest rows)."""
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return f"{np.mean(finite):.{digits}f}" if finite else "nan"


@functools.lru_cache(maxsize=1)
def source_commit() -> str | None:
    """The git commit of the source tree this package runs from ("+dirty" if it has
    uncommitted changes); outside a git checkout, $ADASAC_SOURCE_COMMIT (for a copy of the
    tree made without .git), else None."""
    import subprocess

    root = pathlib.Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()  # fmt: skip
        status = ["git", "status", "--porcelain", "--untracked-files=no"]
        dirty = subprocess.run(status, cwd=root, capture_output=True, text=True, timeout=10)
        dirty = dirty.stdout
    except (OSError, subprocess.SubprocessError):
        return os.environ.get("ADASAC_SOURCE_COMMIT") or None
    return head + ("+dirty" if dirty.strip() else "")


VALIDATION_METRICS = (*OUTCOMES, "return")
"""Per-episode values whose mean each periodic validation logs as validation/<name>."""


def validation_row(episodes: dict) -> dict:
    """metrics.jsonl's validation/<metric> entries of one validation evaluation."""
    return {f"validation/{k}": float(np.mean(episodes[k])) for k in VALIDATION_METRICS}


def last_validations(rows: list[dict], last: int) -> dict:
    """Mean of the last `last` periodic validation evaluations in a run's metric rows (an
    empty dict when there were none)."""
    evaluated = [r for r in rows if "validation/success" in r]
    if not evaluated:
        return {}
    tail = evaluated[-last:]
    out = {f"{k}_rate" if k != "return" else k: float(np.mean([r[f"validation/{k}"] for r in tail]))
           for k in VALIDATION_METRICS}  # fmt: skip
    out.update(evaluations=len(tail), iterations=[r["iteration"] for r in tail])
    return out


def final_tests(policy, params, cfg: dict, n: int) -> dict:
    """Per-episode results of the final policies (one or n seeds) on the test layouts: `eval`
    (the run's scene, deterministic), `eval_stochastic` (if set), and `eval_<scene>` for each
    robustness scene. Every seed plays the same layouts."""
    keys = _keys("test", cfg)
    jobs = [("eval", None, True)]
    if cfg["stochastic_eval"]:
        jobs.append(("eval_stochastic", None, False))
    jobs += [(f"eval_{name}", name, True) for name in cfg["robustness_scenes"]]
    results = {}
    for name, scene_name, deterministic in jobs:
        scene = scene_config(cfg, scene_name)
        results[name] = evaluate_seeds(policy, params, scene, keys, deterministic, n)
    return results


def evaluate_seeds(policy, params, scene, keys, deterministic: bool, n: int) -> dict:
    """Per-episode results of one (n = 1) or n seeds' policies on the episodes of `keys`,
    the seeds one after another through the one-seed evaluator (one compile; the episodes of
    a seed are batched already). With n > 1 every array has a leading seed axis."""
    evaluator = _compiled_evaluator(policy, scene, keys.shape[0], deterministic)
    evaluate = compile_ahead(evaluator, _take(params, 0, n), keys).result()
    per_seed = [jax.device_get(evaluate(_take(params, i, n), keys)) for i in range(n)]
    if n == 1:
        return per_seed[0]
    return {k: np.stack([r[k] for r in per_seed]) for k in per_seed[0]}


def _keys(split: str, cfg: dict) -> jax.Array:
    episodes = cfg["eval_episodes"] if split == "test" else cfg["validation_episodes"]
    return layouts.episode_keys(split, episodes)


_NOT_IN_PROGRAM = ("total_episodes", "total_env_steps", "checkpoint_every", "keep_checkpoints",
                   "seed", "preset", "resume_changes", *SAME_IN_A_GROUP)  # fmt: skip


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
    return _seed_program(json.dumps(_program_key(cfg), sort_keys=True), num_seeds)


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
def _compiled_evaluator(policy, scene: envs.SceneConfig, episodes: int, deterministic: bool):
    env = envs.NavEnv(scene, batch_size=episodes)
    return jax.jit(make_evaluator(env, policy, episodes, deterministic))


def compile_evaluation(
    policy, params, scene: envs.SceneConfig, episodes: int, split: str = "test",
    deterministic: bool = True,
) -> concurrent.futures.Future:  # fmt: skip
    """The evaluator of evaluate_policy(...) with these arguments, compiling on a thread."""
    evaluator = _compiled_evaluator(policy, scene, episodes, deterministic)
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
