"""train.py's settings: the flags (TrainArgs), a preset resolved into a validated config dict,
the scene a config trains on, and which flags a resume may change."""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax

import envs
from adasac_jax import layouts
from adasac_jax.algorithms import (
    ALGORITHMS,
    SAC_VARIANTS,
    TRAIN_FIELDS,
    check_devices,
    family,
    preset_values,
    switches,
)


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
    reward_weighting: Literal["fixed", "adaptive"] | None = None
    """The reward's weighting (envs.RewardConfig.weighting): adaptive moves (w1, w2, w3) with
    obstacle density and goal proximity (paper section 3.1), fixed keeps them. Works with
    every algorithm; in the SAC family the name decides it (adaptive for improved_sac and
    sac_ar), and a different value is refused with the name that has it. Default: the
    name's for SAC, fixed for PPO and Q-learning."""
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
        reward_weighting=reward_weighting(args.algo, args.reward_weighting),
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


def reward_weighting(algo: str, given: str | None = None) -> str:
    """The reward weighting of a run of `algo` with --reward-weighting `given` (None: unset):
    a SAC-family name decides it; PPO and Q-learning take `given`, fixed by default."""
    named = "adaptive" if switches(algo).adaptive_reward else "fixed"
    if given is None:
        return named
    if given not in ("fixed", "adaptive"):
        raise ValueError(f"reward_weighting must be 'fixed' or 'adaptive', got {given!r}")
    if family(algo) == "sac" and given != named:
        wanted = (given == "adaptive", switches(algo).adaptive_lr)
        other = next(name for name, pair in SAC_VARIANTS.items() if pair == wanted)
        raise ValueError(f"{algo} trains with the {named} reward weighting; --algo {other} "
                         f"is SAC with the {given} one")  # fmt: skip
    return given


def scene_config(cfg: dict, scene_name: str | None = None) -> envs.SceneConfig:
    """The run's scene (or, with `scene_name`, another scene with the run's settings)."""
    scene = envs.default_config(scene_name or cfg["scene"])
    weighting = reward_weighting(cfg["algo"], cfg.get("reward_weighting"))
    reward = dataclasses.replace(scene.reward, weighting=weighting)
    weights = cfg.get("reward_weights")
    if weights is not None:
        if weighting == "adaptive":
            raise ValueError("--reward-weights sets fixed weights; the adaptive weighting "
                             "moves them itself")  # fmt: skip
        if len(weights) != 3:
            raise ValueError(f"reward_weights must be three numbers w1 w2 w3, got {weights!r}")
        reward = dataclasses.replace(reward, w1=weights[0], w2=weights[1], w3=weights[2])
    scene = scene.replace(reward=reward, **{key: cfg[key] for key in SCENE_FIELDS})
    return envs.with_settings(scene, cfg.get("scene_overrides") or {}).validate()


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


def resume_changes(saved: dict, cfg: dict) -> dict:
    """{setting: {"from": saved value, "to": new value}} for the RESUME_FLAGS `cfg` changes."""
    return {key: {"from": saved.get(key), "to": cfg[key]} for key in RESUME_FLAGS
            if key in cfg and saved.get(key) != cfg[key]}  # fmt: skip


SAME_IN_A_GROUP = ("eval_episodes", "eval_every", "validation_episodes", "validation_last",
                   "robustness_scenes", "stochastic_eval", "checkpoint_buffer")  # fmt: skip
"""Settings, beside the program's, that every seed of a multi-seed program shares."""
