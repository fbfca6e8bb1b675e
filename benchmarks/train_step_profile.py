"""Where a SAC training step's time goes: the env step, the policy's action, the buffer write
and the gradient updates, each timed alone at one batch size.

    python benchmarks/train_step_profile.py                          # gpu preset, 1024 envs
    python benchmarks/train_step_profile.py --num-envs 1024 4096 --algo improved_sac
    python benchmarks/train_step_profile.py --brax --set batch_size=512 grad_updates_per_step=8

A training step (one batched env step, then `grad_updates_per_step` updates) is the env step
of the policy's actions (`act + env step`), then `collect`'s buffer write, observation
statistics and counters (`act + collect`), then the updates. The two `training step` rows
time whole training iterations (`train_iteration` with `--steps` steps) with the
preset's updates and with one, so their difference is (updates - 1) updates; the `train.py's
program` row times the iteration train.py runs (`trainer.compiled_program`, prefilled, the
preset's steps per iteration), which train_throughput.py times too; the derived lines under
the table subtract rows. Every row is one jitted lax.scan of `--steps` batched calls
(compile excluded; the last column is the first run's seconds, compile included), printed as
soon as it is timed. The gpu preset's values (`--set` overrides them, as train.py's flags
do), with a `--buffer-size` replay (200k, as train_throughput.py); no prefill: the buffer
holds the rows the timed steps wrote, which costs a sample no more than a full one.
`--brax` adds Brax's SAC training step on the same env and values, rebuilt from Brax's own
pieces (benchmarks/brax_reference.py): its experience collection, its one sample and scan of
updates, and the two together.
"""

from __future__ import annotations

import argparse
import functools
import itertools

import jax
import jax.numpy as jnp
from common import hardware, overrides, scene_overrides, time_calls

import envs
from adasac_jax import parallel, trainer
from adasac_jax.algorithms import make_algorithm
from adasac_jax.offpolicy import make_collector

FAMILY = ("sac", "improved_sac")
TRAIN_PY = "train.py's program: prefilled, the preset's steps per iteration"


def _time(fn, carry, steps: int, repeats: int) -> tuple[float, float]:
    """Microseconds per call of `fn(carry, key) -> carry` in a scan of `steps`, and the
    seconds of the first run (compile included)."""

    def run(carry, key):
        return jax.lax.scan(lambda c, k: (fn(c, k), None), carry, jax.random.split(key, steps))[0]

    # donated, as the trainer donates its state (else each call copies the replay buffer);
    # the pieces share their first carry, so each gets a copy
    return _per_step_us(
        jax.jit(run, donate_argnums=0), jax.tree.map(jnp.copy, carry), steps, repeats
    )


def _per_step_us(run, carry, steps: int, repeats: int) -> tuple[float, float]:
    """`run(carry, key) -> carry` of `steps` batched steps: microseconds per batched step, and
    the first call's seconds."""
    per_call_s, first_s = time_calls(run, carry, repeats)
    return 1e6 * per_call_s / steps, first_s


def resolved(algo: str, num_envs: int, steps: int | None, buffer_size: int, values: dict) -> dict:
    """The gpu preset's config with these sizes (`steps` None: the preset's steps per
    iteration), validated (a bad value raises ValueError)."""
    args = trainer.TrainArgs(
        algo=algo, preset="gpu", progress=False, devices=1, num_envs=num_envs,
        steps_per_iteration=steps, buffer_size=buffer_size, **values,
    )  # fmt: skip
    return trainer.resolve(args)


def program(algo: str, num_envs: int, steps: int, buffer_size: int, values: dict):
    """(resolved config, env, algorithm) of the gpu preset with these sizes."""
    cfg = resolved(algo, num_envs, steps, buffer_size, values)
    env = envs.AutoReset(envs.NavEnv(trainer.scene_config(cfg)))
    return cfg, env, make_algorithm(algo, cfg, env)


def profile(algo: str, num_envs: int, steps: int, repeats: int, buffer_size: int, values: dict):
    """Yields (piece, us per batched step, first run s) as each piece is timed."""
    cfg, env, sac = program(algo, num_envs, steps, buffer_size, values)
    updates = cfg["grad_updates_per_step"]
    state = jax.jit(sac.init)(jax.random.PRNGKey(0))
    step_batch = envs.batch_step(env)
    collect = make_collector(env, num_envs, cfg["normalize_obs"])

    def act(params, obs, key):
        """The training policy's exploring action, one key per env (as sac.py's act)."""
        keys = parallel.row_keys(key, num_envs)
        return jax.vmap(sac.policy, in_axes=(None, 0, 0))(params, obs, keys)

    def random_action(key):
        return jax.random.uniform(key, (num_envs, env.action_size), minval=-1, maxval=1)

    def policy_action(s, key):
        return act(s.policy_params, s.env_state.obs, key)

    def policy_only(s, key):
        """The action of observations nudged by it, so that XLA cannot hoist the network out
        of the loop."""
        env_state = s.env_state
        obs = env_state.obs + 1e-6 * policy_action(s, key).sum(-1, keepdims=True)
        return s.replace(env_state=env_state.replace(obs=obs))

    # every piece carries the whole training state, as the training step does
    pieces = {
        "env step, random actions": lambda s, k: s.replace(
            env_state=step_batch(s.env_state, random_action(k))
        ),
        "policy: act": policy_only,
        "act + env step": lambda s, k: s.replace(
            env_state=step_batch(s.env_state, policy_action(s, k))
        ),
        "act + collect (env step, buffer write, statistics)": lambda s, k: collect(
            s, *(policy_action(s, k),) * 2
        )[0],
    }
    for name, fn in pieces.items():
        yield (name, *_time(fn, state, steps, repeats))
    for n in dict.fromkeys((updates, 1)):  # the preset's updates, then one
        one = {**values, "grad_updates_per_step": n}
        train = sac if n == updates else program(algo, num_envs, steps, buffer_size, one)[2]
        iterate = jax.jit(train.train_iteration, donate_argnums=0)
        state = jax.jit(train.init)(jax.random.PRNGKey(0))
        us, first_s = _per_step_us(functools.partial(_state_only, iterate), state, steps, repeats)
        yield f"training step, {n} update{'s' * (n > 1)}", us, first_s
    yield (TRAIN_PY, *trainer_iteration(algo, num_envs, buffer_size, values, repeats))


def trainer_iteration(algo: str, num_envs: int, buffer_size: int, values: dict, repeats: int):
    """Microseconds per batched step of train.py's own program (trainer.compiled_program:
    prefilled, the preset's steps per iteration), and its first call's seconds."""
    cfg = resolved(algo, num_envs, None, buffer_size, values)
    _, init, prefill, iterate = trainer.compiled_program(cfg)
    state = jax.block_until_ready(prefill(init(jax.random.PRNGKey(0))))
    steps = cfg["steps_per_iteration"]
    return _per_step_us(functools.partial(_state_only, iterate), state, steps, repeats)


def brax_profile(num_envs: int, steps: int, repeats: int, buffer_size: int, values: dict):
    """Yields (piece, us per batched step, first run s) of Brax's SAC training step on the
    same env and preset values (benchmarks/brax_reference.py rebuilds it from Brax's pieces)."""
    import brax_reference

    cfg = resolved("sac", num_envs, steps, buffer_size, values)
    init, experience, updates = brax_reference.make_sac_step(
        cfg, cfg["scene"], **scene_overrides(cfg)
    )
    state = jax.jit(init)(jax.random.PRNGKey(0))
    n = cfg["grad_updates_per_step"]
    pieces = {
        "Brax's SAC: experience (act, env step, statistics, insert)": experience,
        f"Brax's SAC: one sample, {n} updates": updates,
        "Brax's SAC: training step": lambda s, k: updates(experience(s, k), jax.random.split(k)[1]),
    }
    for name, fn in pieces.items():
        yield (name, *_time(fn, state, steps, repeats))


def _state_only(iterate, state, _key):
    return iterate(state)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=FAMILY, default="sac")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1024])
    parser.add_argument("--buffer-size", type=int, default=200_000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE",
        help="train.py fields over the gpu preset (grad_updates_per_step=8)",
    )  # fmt: skip
    parser.add_argument(
        "--brax", action="store_true",
        help="also Brax's SAC training step, piece by piece (--algo sac only)",
    )  # fmt: skip
    args = parser.parse_args()
    if args.brax and args.algo != "sac":
        raise SystemExit(f"--brax compares with Brax's SAC: use --algo sac, not {args.algo}")
    for name, value in (("--steps", args.steps), ("--repeats", args.repeats)):
        if value < 1:
            raise SystemExit(f"{name} must be positive, got {value}")
    values = overrides(args.set)
    for num_envs in args.num_envs:
        try:  # a bad size or value: one line naming it, before anything compiles
            resolved(args.algo, num_envs, args.steps, args.buffer_size, values)
        except ValueError as error:
            raise SystemExit(f"train_step_profile.py: {error}") from None
    print(hardware(f"algo {args.algo}", "preset gpu", f"buffer {args.buffer_size:,}",
                   *(f"{k}={v}" for k, v in values.items())))  # fmt: skip
    for num_envs in args.num_envs:
        print(f"\n{num_envs} envs\n")
        print("| piece | us per batched step | first run s |")
        print("|---|---|---|", flush=True)
        rows = {}
        timed = profile(args.algo, num_envs, args.steps, args.repeats, args.buffer_size, values)
        if args.brax:
            brax_rows = brax_profile(num_envs, args.steps, args.repeats, args.buffer_size, values)
            timed = itertools.chain(timed, brax_rows)
        for name, us, first_s in timed:
            rows[name] = us
            print(f"| {name} | {us:,.0f} | {first_s:.1f} |", flush=True)
        training = [k for k in rows if k.startswith("training step")]
        print(f"\nagainst the {training[0]} ({rows[training[0]]:,.0f} us):")
        for name, us in {**rows, **derive(rows)}.items():
            print(f"  {name}: {us:,.0f} us, {us / rows[training[0]]:.0%}")


def derive(rows: dict) -> dict:
    """The pieces that are differences of rows: collect's work beyond the env step, one
    update (the slope between the two training rows) and what is left of the training step."""
    collect = rows["act + collect (env step, buffer write, statistics)"]
    out = {"buffer write + statistics (collect - act - env step)": collect - rows["act + env step"]}
    trained = {
        int(name.split(", ")[1].split()[0]): us
        for name, us in rows.items()
        if name.startswith("training step")
    }
    if len(trained) == 2:
        many, one = max(trained), min(trained)
        per_update = (trained[many] - trained[one]) / (many - one)
        out["one update (slope of the training rows)"] = per_update
        out[f"{many} updates (the slope x {many})"] = many * per_update
        out["the rest (training step - act - collect - updates)"] = (
            trained[many] - collect - many * per_update
        )
    if TRAIN_PY in rows and trained:
        out["train.py's program - the training step"] = rows[TRAIN_PY] - trained[max(trained)]
    return out


if __name__ == "__main__":
    main()
