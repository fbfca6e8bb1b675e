"""Evaluate a trained run on fresh layouts (the paper's 500 test episodes by default).

python eval.py runs/improved_sac_dynamic_s0                     # final policy, its own scene
python eval.py runs/improved_sac_dynamic_s0 --scene dense       # robustness on another scene
python eval.py runs/improved_sac_dynamic_s0 --checkpoint 40 --stochastic --render 3
python eval.py runs/improved_sac_dynamic_s0 --set lidar_dropout=0.1 action_latency=2   # sim2real

Writes eval_<scene>[_<checkpoint>][_stochastic].json and .md into the run directory (or --out)
and prints the Markdown table.
"""

import dataclasses
import json
import os
import pathlib
import sys

from adasac_jax import runtime

runtime.apply_defaults()  # the same JAX settings as train.py, before JAX starts

import tyro  # noqa: E402

import envs  # noqa: E402
from adasac_jax import layouts  # noqa: E402
from adasac_jax.algorithms import make_algorithm  # noqa: E402
from adasac_jax.checkpoint import CheckpointError  # noqa: E402
from adasac_jax.config import scene_config, validate  # noqa: E402
from adasac_jax.evaluation import markdown_table  # noqa: E402
from adasac_jax.programs import evaluate_policy  # noqa: E402
from adasac_jax.run_dir import load_policy_params, read_config  # noqa: E402


@dataclasses.dataclass
class EvalArgs:
    """Test episodes of a run's policy on fresh layouts from seeds no training run used."""

    run_dir: tyro.conf.Positional[str]
    """Run directory written by train.py."""
    episodes: int = 500
    """Test episodes, all played in parallel (the paper uses 500)."""
    scene: str | None = None
    """Evaluate on another scene than the training one (for example dense)."""
    checkpoint: int | None = None
    """Evaluate the policy of this checkpoint (an iteration) instead of the final one."""
    stochastic: bool = False
    """Sample actions from the policy instead of taking its deterministic action."""
    set: tuple[str, ...] = ()
    """Sim-to-real settings to evaluate under, as KEY=VALUE (for example lidar_dropout=0.1,
    action_latency=2, friction_range=0.5,0.8; keys: envs.SIM2REAL_FIELDS), on top of the
    run's own (those it trained under); no retraining."""
    clean: bool = False
    """Evaluate without the sim-to-real settings the run trained under (before --set)."""
    split: str = "test"
    """Layout set: test (held out, what tables report) or validation (for choosing settings);
    the same layouts for every run (adasac_jax/layouts.py)."""
    random: bool = False
    """Evaluate uniformly random actions on the same test layouts instead (a baseline)."""
    render: int = 0
    """Also write videos of this many episodes (needs MUJOCO_GL=egl or osmesa)."""
    plot: int = 0
    """Also draw this many episodes top down in one PNG (path, movers' tracks; no OpenGL)."""
    video_format: str = "gif"
    """gif, or mp4 (needs the imageio-ffmpeg package)."""
    out: str | None = None
    """Folder for the results (default: the run directory)."""


def main() -> int:
    args = tyro.cli(EvalArgs)
    run = pathlib.Path(args.run_dir)
    try:
        if args.episodes < 1:
            raise ValueError(f"episodes must be positive, got {args.episodes}")
        if args.render < 0 or args.plot < 0:
            what = "render" if args.render < 0 else "plot"
            raise ValueError(f"{what} must be non-negative, got {getattr(args, what)}")
        if args.video_format not in ("gif", "mp4"):
            raise ValueError(f"unknown video format {args.video_format!r}; use gif or mp4")
        layouts.check_split(args.split)
        if not run.is_dir():
            raise CheckpointError(f"no run directory at {run}")
        out = pathlib.Path(args.out) if args.out else run
        check_writable(out)  # before the evaluation, not after it
        cfg = read_config(run)
        validate(cfg)
        trained_on = cfg["scene"]
        if args.scene is not None:
            envs.default_config(args.scene)
            cfg["scene"] = args.scene
        settings = envs.parse_settings(args.set)
        cfg["scene_overrides"] = {
            **({} if args.clean else cfg.get("scene_overrides", {})),
            **settings,
        }
        scene = scene_config(cfg)
        env = envs.NavEnv(scene, batch_size=cfg["num_envs"])
        algo = make_algorithm(cfg["algo"], cfg, envs.AutoReset(env))
        params = load_policy_params(run, cfg, algo, args.checkpoint)
        policy = algo.policy
        if args.random:
            from envs.render import random_policy

            policy, params = random_policy, None
        result = evaluate_policy(
            policy, params, scene, args.episodes, args.split,
            deterministic=not (args.stochastic or args.random),
        )  # fmt: skip
        episodes = result.pop("episodes")
    except (ValueError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    result.update(
        run=str(run), algo="random" if args.random else cfg["algo"], trained_on=trained_on,
        scene=cfg["scene"],
        checkpoint=args.checkpoint, deterministic=not args.stochastic, split=args.split,
        control_dt=scene.control_dt,
        sim2real=scene.sim2real_settings,
        episodes={k: v.round(5).tolist() for k, v in episodes.items()},
    )  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    stem = f"eval_{cfg['scene']}" + ("_validation" if args.split == "validation" else "")
    stem += f"_ckpt{args.checkpoint}" if args.checkpoint is not None else ""
    stem += "_stochastic" if args.stochastic else ""
    stem += "_clean" if args.clean else ""
    stem += "".join(f"_{k}-{_text(v)}" for k, v in settings.items())
    who = "uniformly random actions" if args.random else cfg["algo"]
    stem += "_random" if args.random else ""
    title = (
        f"{who} (run of {cfg['algo']} trained on {trained_on}), tested on {cfg['scene']}: "
        f"{args.episodes} episodes, {'stochastic' if args.stochastic else 'deterministic'}"
    )
    on = scene.sim2real_settings
    title += ", sim-to-real settings: " + (
        ", ".join(f"{k}={_text(v)}" for k, v in on.items()) if on else "none"
    )
    table = f"## {title}\n\n{markdown_table(result['eval'], scene.control_dt)}\n"  # fmt: skip
    _write(out / f"{stem}.json", json.dumps(result, indent=2))
    _write(out / f"{stem}.md", table)
    print(table)
    if args.render:
        try:
            paths = _render(policy, params, scene, args, out / f"{stem}_videos")
        except Exception as err:  # no GL back end, no ffmpeg
            print(f"error: rendering failed: {err}", file=sys.stderr)
            return 2
        print("videos: " + ", ".join(map(str, paths)))
    if args.plot:
        name = f"{who}, the first {args.plot} {args.split} episodes of {cfg['scene']}"
        print(f"plot: {_plot(policy, params, scene, args, out / f'{stem}_episodes.png', name)}")
    return 0


def check_writable(out: pathlib.Path) -> None:
    """A ValueError unless `out` is (or can be made) a folder we may write to."""
    existing = out
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"cannot write results to {out}: {existing} is not a directory")
    if not os.access(existing, os.W_OK):
        raise ValueError(f"cannot write results to {out}: {existing} is not writable")


def _text(value) -> str:
    """A setting's value as --set writes it (a range as LOW,HIGH)."""
    return ",".join(map(str, value)) if isinstance(value, tuple | list) else str(value)


def _write(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _render(policy, params, scene, args, folder: pathlib.Path) -> list[pathlib.Path]:

    from envs import render

    env = envs.NavEnv(scene, batch_size=1)  # one episode at a time
    folder.mkdir(parents=True, exist_ok=True)
    keys = layouts.episode_keys(args.split, args.render)  # the first episodes of the set
    paths = []
    for i, key in enumerate(keys):
        frames = render.render_episode(env, policy, params, key)
        path = folder / f"episode_{i}.{args.video_format}"
        paths.append(render.write_video(frames, path, fps=1.0 / scene.control_dt))
    return paths


def _plot(policy, params, scene, args, path: pathlib.Path, title: str) -> pathlib.Path:
    from envs import render

    env = envs.NavEnv(scene, batch_size=1)  # one episode at a time
    keys = layouts.episode_keys(args.split, args.plot)  # the first episodes of the set
    episodes = [render.episode_states(env, policy, params, key) for key in keys]
    return render.plot_episodes(env, episodes, path, title)


if __name__ == "__main__":
    sys.exit(main())
