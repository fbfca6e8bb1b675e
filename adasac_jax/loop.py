"""The host loop that trains the seeds of one program together: metrics rows, periodic
validation, checkpoint cadence, the NaN guard, stop signals, progress, and the final tests."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import pathlib
import signal
import sys
import threading
import time

import jax
import numpy as np
from tqdm import tqdm

import adasac_jax
from adasac_jax import layouts
from adasac_jax.checkpoint import Checkpointer, WriteError, describe
from adasac_jax.config import SAME_IN_A_GROUP, resume_changes, scene_config
from adasac_jax.evaluation import summarise
from adasac_jax.metrics import read_metrics
from adasac_jax.programs import (
    NOT_IN_PROGRAM,
    compile_ahead,
    evaluate_seeds,
    evaluator_program,
    program_key,
    put_seed,
    seed_program,
    take_seed,
)
from adasac_jax.report import hardware
from adasac_jax.run_dir import (
    atomic_write,
    is_writer,
    json_text,
    policy_bytes,
    read_config,
    restore_intact,
    source_commit,
)
from envs.nav_env import OUTCOMES


class TrainingDiverged(RuntimeError):
    """A loss or parameter became NaN or Inf."""


class Interrupted(RuntimeError):
    """Training stopped on SIGINT or SIGTERM after checkpointing every seed."""


def budget_reached(cfg: dict, counters) -> bool:
    episodes, steps = int(counters.episodes), int(counters.env_steps)
    if cfg["total_episodes"] is not None and episodes >= cfg["total_episodes"]:
        return True
    return cfg["total_env_steps"] is not None and steps >= cfg["total_env_steps"]


@dataclasses.dataclass
class RunOutcome:
    """How one seed of a training program ended: its summary, or why it stopped."""

    run_dir: pathlib.Path
    seed: int
    summary: dict | None
    error: str | None = None


def check_group(runs: list[tuple[pathlib.Path, dict, bool]]) -> None:
    """A ValueError unless the runs can train as one program."""
    if not runs:
        raise ValueError("no runs to train")
    first_dir, first, _ = runs[0]
    for run_dir, cfg, _ in runs[1:]:
        if program_key(cfg) != program_key(first):
            differ = sorted(k for k in set(cfg) | set(first)
                            if k not in NOT_IN_PROGRAM and cfg.get(k) != first.get(k))  # fmt: skip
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
            seed_state, had_buffer = restore_intact(checkpointers[i], take_seed(state, i, n))
            changes = resume_changes(read_config(run_dir), cfgs[i])
            rates = {k: c["to"] for k, c in changes.items() if k in algo.learning_rates}
            seed_state = algo.set_learning_rates(seed_state, rates)
            state = put_seed(state, i, n, seed_state)
            fresh[i] = not had_buffer  # refill a replay buffer that was not saved (n == 1)
            iteration = int(seed_state.counters.iteration)
            if changes:
                record = {"iteration": iteration, **changes}
                cfgs[i]["resume_changes"] = [*cfgs[i].get("resume_changes", []), record]
                if writer:
                    atomic_write(run_dir / "config.json", json_text(cfgs[i], indent=2).encode())
            if is_writer():
                changed = "".join(f"; {k} {c['from']} -> {c['to']}" for k, c in changes.items())
                print(f"resuming {run_dir} from iteration {iteration}{changed}", file=sys.stderr,
                      flush=True)  # fmt: skip
            rows = read_metrics(run_dir, int(seed_state.counters.iteration), missing_ok=True)
            offsets[i] = rows[-1]["wall_time"] if rows else 0.0
            if writer:
                atomic_write(metrics_path, "".join(json_text(r) + "\n" for r in rows).encode())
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
    one_params = take_seed(state.policy_params, 0, n)
    counts = [cfg0["eval_episodes"]] + [cfg0["validation_episodes"]] * bool(cfg0["eval_every"])
    for count in counts:
        evaluator = evaluator_program(algo.policy, scene, count, True)
        compile_ahead(evaluator, one_params, jax.numpy.zeros((count, 2), jax.numpy.uint32))

    every = cfg0["eval_every"]
    loop_began = time.perf_counter()
    start = loop_began - offsets
    unit = "env_steps" if cfg0["total_env_steps"] else "episodes"
    budgets = [cfg["total_env_steps"] or cfg["total_episodes"] for cfg in cfgs]

    def host_counters(state):  # every seed's counters in one transfer
        counters = jax.device_get(state.counters)
        return [take_seed(counters, i, n) for i in range(n)]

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
                        atomic_write(dirs[i] / "diverged.json",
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
                        row.update(
                            validation_row({k: take_seed(v, i, n) for k, v in result.items()})
                        )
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
                    checkpointers[i].save(row["iteration"], take_seed(state, i, n))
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
                checkpointers[i].save(iteration, take_seed(state, i, n))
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
                checkpointers[i].save(iteration, take_seed(state, i, n))
        checkpointers[i].close()
    params = jax.device_get(state.policy_params)  # replicated over devices: one host copy
    if writer:
        for i in finished:
            policy = take_seed(params, i, n)
            atomic_write(dirs[i] / "policy.msgpack", policy_bytes(cfgs[i]["algo"], policy))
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
            seed_episodes = {k: take_seed(v, i, n) for k, v in result.items()}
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
            atomic_write(dirs[i] / "test_episodes.json", json_text(episodes).encode())
            atomic_write(dirs[i] / "final.json", json_text(summary, indent=2).encode())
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


def _keys(split: str, cfg: dict) -> jax.Array:
    episodes = cfg["eval_episodes"] if split == "test" else cfg["validation_episodes"]
    return layouts.episode_keys(split, episodes)
