"""Time to success: wall-clock seconds from the start of a run (compile included) until a
deterministic evaluation over `--eval-episodes` fresh layouts first reaches `--target` success,
for our trainers and for Brax's own SAC and PPO on the same env.

    python benchmarks/time_to_success.py                                 # ours, gpu preset
    python benchmarks/time_to_success.py --algos improved_sac --brax sac ppo --seeds 0 1 2
    python benchmarks/time_to_success.py --algos improved_sac --set grad_updates_per_step=16

Ours: `python train.py`'s programs (the `gpu` preset unless `--preset`), compiled as train.py
does (train_iteration, and here the evaluator too, compile on threads while prefill compiles
and runs; `--serial-compile`: one after the other, as before 0.3.2), the time until all are
compiled and the buffer is prefilled also reported alone ("compile+prefill s"); every
`--eval-every` env steps the policy plays `--eval-episodes` test episodes (the same layouts
each time, keys no training run uses), the evaluation's time counted in the wall clock and also
reported alone ("of which evaluating"; Brax's is not separable: nan). A run stops at the target
or after `--budget-s` seconds. Brax: `brax.training.agents.{sac,ppo}.train` with the same
preset values (benchmarks/brax_reference.py), its deterministic evaluator over the same number
of episodes at the same interval, stopped from its progress callback; its compile time is not
separable, so the table gives its time to the first evaluation (compile, prefill, the
evaluation of the untrained policy) in that column.
"""

from __future__ import annotations

import argparse
import importlib
import math
import time

import jax
import numpy as np
from common import compile_cache, hardware, overrides, scene_overrides, train_args

import envs
from adasac_jax import config, layouts, programs, trainer
from adasac_jax.algorithms import preset_values
from adasac_jax.evaluation import make_evaluator


class Reached(Exception):
    """Raised from Brax's progress callback to stop its trainer at the target."""


def ours(algo: str, seed: int, args) -> dict:
    jax.clear_caches()
    programs.forget_compiled()  # every run compiles (or reads the persistent cache) anew
    start = time.perf_counter()
    cfg = trainer.resolve(train_args(algo, seed, args))
    algo_fns, init, prefill, iterate = trainer.compiled_program(cfg)
    scene = trainer.scene_config(cfg)
    evaluator = jax.jit(
        make_evaluator(envs.NavEnv(scene), algo_fns.policy, args.eval_episodes, deterministic=True)
    )
    key = jax.random.PRNGKey(seed)
    eval_key = layouts.episode_keys("validation", args.eval_episodes)  # never the test set
    tic = time.perf_counter()
    if args.serial_compile:  # one program after the other (train.py before 0.3.2)
        abstract = jax.eval_shape(init, key)
        init, prefill, iterate, evaluate = (
            init.lower(key).compile(), prefill.lower(abstract).compile(),
            iterate.lower(abstract).compile(),
            evaluator.lower(abstract.policy_params, eval_key).compile(),
        )  # fmt: skip
        state = prefill(init(key))
    else:  # as train.py: train_iteration (and here the evaluator) compile while prefill runs
        state = init(key)
        iterating = trainer.compile_ahead(iterate, state)
        evaluating = trainer.compile_ahead(evaluator, state.policy_params, eval_key)
        state = prefill(state)
        iterate, evaluate = iterating.result(), evaluating.result()
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - tic
    evals, next_eval, eval_s, metrics = [], 0, 0.0, {}
    while True:
        steps = int(state.counters.env_steps)
        if steps >= next_eval:
            tic = time.perf_counter()
            outcome = jax.device_get(evaluate(state.policy_params, eval_key))
            success = float(np.mean(outcome["success"]))
            eval_s += time.perf_counter() - tic
            evals.append((time.perf_counter() - start, steps, success, eval_s))
            details = {k: float(np.mean(outcome[k])) for k in ("collision", "timeout")}
            if "q_mean" in metrics:  # the critic's estimate over the last update batches
                details["q_mean"] = float(metrics["q_mean"])
            report(f"ours: {algo}", seed, evals[-1], details)
            next_eval = steps + args.eval_every
            if success >= args.target or evals[-1][0] > args.budget_s:
                break
        state, metrics = iterate(state)
    return row(f"ours: {algo}", seed, compile_s, evals, args)


def check_settings(args) -> None:
    """Every run's values validated as train.py would before any runs, Brax's too: Brax's
    trainers take our SAC's and PPO's values and would fail late, or not at all, on a bad one,
    and a value the harness does not pass to Brax would compare unlike settings."""
    for algo in [*args.algos, *args.brax]:
        try:
            trainer.resolve(train_args(algo, 0, args))
        except ValueError as error:
            raise SystemExit(f"{algo}: {error}") from None
    if not args.brax:
        return
    import brax_reference

    env = brax_reference.brax_env(args.scene)
    for which in args.brax:
        taken = brax_reference.fields_taken(which, preset_values(args.preset, which), env)
        for key in args.set:
            if key not in taken and key not in config.SCENE_FIELDS:
                raise SystemExit(f"--set {key}: Brax's {which.upper()} has no counterpart; "
                                 "run ours alone to vary it")  # fmt: skip


def brax_run(which: str, seed: int, args) -> dict:
    import brax_reference

    brax_reference.restore_device_put_replicated()
    brax_train = importlib.import_module(f"brax.training.agents.{which}.train")
    cfg = {**preset_values(args.preset, which), **args.set}
    env = brax_reference.brax_env(args.scene, **scene_overrides(cfg))
    kwargs = brax_reference.TRAINER_KWARGS[which](cfg, env)
    budget_steps = args.brax_env_steps
    evals = []
    start = time.perf_counter()

    def progress(steps, metrics):
        success = float(metrics.get("eval/episode_success", math.nan))
        evals.append((time.perf_counter() - start, int(steps), success, math.nan))
        report(f"brax.training {which.upper()}", seed, evals[-1])
        if success >= args.target or evals[-1][0] > args.budget_s:
            raise Reached

    jax.clear_caches()
    try:
        brax_train.train(
            environment=env,
            num_timesteps=budget_steps,
            num_evals=max(2, budget_steps // args.eval_every),
            num_eval_envs=args.eval_episodes,
            progress_fn=progress,
            seed=seed,
            **kwargs,
        )
    except Reached:
        pass
    first = evals[0][0] if evals else math.nan
    return row(f"brax.training {which.upper()}", seed, first, evals, args)


def report(name: str, seed: int, evaluation: tuple, details: dict | None = None) -> None:
    """One line per evaluation, as it happens: the learning curve behind the table's row (for
    ours, also how the other episodes ended and, off-policy, the last iteration's mean Q)."""
    seconds, steps, success, _ = evaluation
    ends = "".join(f", {k} {v:.3f}" for k, v in (details or {}).items())
    print(f"  {name}, seed {seed}: {seconds:7.1f} s, {steps:>12,} env steps, "
          f"success {success:.3f}{ends}", flush=True)  # fmt: skip


def row(name: str, seed: int, compile_s: float, evals: list, args) -> dict:
    hit = next((e for e in evals if e[2] >= args.target), None)
    return {
        "trainer": name,
        "seed": seed,
        f"reached {args.target:.0%}": "yes" if hit else "no",
        "seconds to target": hit[0] if hit else math.nan,
        "of which evaluating": hit[3] if hit else math.nan,
        "compile+prefill s": compile_s,
        "env steps at target": hit[1] if hit else "-",
        "best success": max((e[2] for e in evals), default=math.nan),
        "evaluations": len(evals),
        "seconds run": evals[-1][0] if evals else math.nan,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="*", default=["improved_sac", "sac", "ppo", "qlearning"])
    parser.add_argument("--brax", nargs="*", default=[], choices=["sac", "ppo"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--preset", default="gpu")
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--target", type=float, default=0.9)
    parser.add_argument("--eval-episodes", type=int, default=256)
    parser.add_argument("--eval-every", type=int, default=200_000, help="env steps")
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--serial-compile", action="store_true",
                        help="one program after the other (train.py before 0.3.2)")  # fmt: skip
    parser.add_argument("--brax-env-steps", type=int, default=50_000_000,
                        help="Brax's num_timesteps (stops at target or budget)")  # fmt: skip
    parser.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE",
                        help="override preset values, for ours and Brax's alike "
                        "(e.g. grad_updates_per_step=16 num_envs=1024)")  # fmt: skip
    args = parser.parse_args()
    args.set = overrides(args.set)
    check_settings(args)
    print(hardware(
        f"scene {args.scene}", f"preset {args.preset}", f"target {args.target:.0%} over "
        f"{args.eval_episodes} deterministic episodes every {args.eval_every:,} env steps",
        f"budget {args.budget_s:.0f} s",
        f"{'serial' if args.serial_compile else 'overlapped'} compile", compile_cache(),
        *(f"{k}={v}" for k, v in args.set.items()),
    ))  # fmt: skip
    header = False
    for seed in args.seeds:
        runs = [(ours, a) for a in args.algos] + [(brax_run, b) for b in args.brax]
        for run, name in runs:
            result = run(name, seed, args)
            if not header:
                print("| " + " | ".join(result) + " |\n|" + "---|" * len(result), flush=True)
                header = True
            cells = [f"{v:,.2f}" if isinstance(v, float) else str(v) for v in result.values()]
            print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
