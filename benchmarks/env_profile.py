"""Where the env step's time goes: each piece timed alone at one batch size.

    python benchmarks/env_profile.py                      # default scene, 1024 envs
    python benchmarks/env_profile.py --batch 16384 --beams 24 360

Each row is one jitted lax.scan of `--steps` batched calls of that piece (compile excluded;
the last column is the first run's seconds, compile included), printed as soon as it is timed
(a run stopped early keeps the rows it reached). The rows add up roughly to the full step:
the auto-reset step = the env step + the resets of the envs that finished
(`AutoReset.step_batch`, as the trainers step; the row below it resets every env and keeps the
finished envs' resets, the way before 0.9); the env step = `n_substeps` physics steps + the
lidar + rewards and observation. The physics step is split further into collision detection
(`mjx.collision`) and the rest. The physics rows draw random wheel commands, as the env's
random actions do; one row holds a constant command instead, to show how much earlier the
batched solver then stops. The collision and lidar rows move the poses they read by up to
0.1 mm on each step, so that XLA cannot hoist them out of the loop (before, it did: those two
rows timed almost nothing); the last row times that move alone.
"""

import argparse

import jax
import jax.numpy as jnp
from common import hardware, time_calls
from mujoco import mjx

import envs


def _time(fn, carry, steps: int, repeats: int) -> tuple[float, float]:
    """Microseconds per batched call of `fn(carry, key) -> carry`, and the seconds of the first
    run (compile included)."""

    @jax.jit
    def run(carry, key):
        return jax.lax.scan(lambda c, k: (fn(c, k), None), carry, jax.random.split(key, steps))[0]

    per_call_s, first_s = time_calls(run, carry, repeats)
    return 1e6 * per_call_s / steps, first_s


def profile(scene: str, batch: int, beams: int, steps: int, repeats: int):
    """Yields (piece, us per batched call, first run s) as each piece is timed, the auto-reset
    step first, so that a run stopped early still prints the rows it reached."""
    env = envs.make(scene, num_lidar_beams=beams)
    wrapped = envs.AutoReset(env)
    m = env.mjx_model
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    state = jax.jit(jax.vmap(wrapped.reset))(keys)
    raw = jax.jit(jax.vmap(env.reset))(keys)
    data, obstacle_xy = state.pipeline_state, state.info["obstacle_xy"]
    top = float(env.wheel_speeds(jnp.array([1.0, 1.0]))[1])  # the fastest wheel command

    def random_action(key):
        return jax.random.uniform(key, (batch, 2), minval=-1, maxval=1)

    def random_ctrl(d, key):
        """Random wheel speeds, as random actions give: a constant command lets the batched
        solver stop early and under-states the physics by about a third."""
        return d.replace(ctrl=jax.random.uniform(key, d.ctrl.shape, minval=-top, maxval=top))

    def moved(d, xy, key):
        """The poses that collision detection and the lidar read (geoms, sites, obstacles)
        moved by up to 0.1 mm, so that each step of the timed loop computes anew: XLA hoists
        out of a loop what depends only on values the loop carries unchanged, and a row fed
        the same poses every step times almost nothing (the lidar row read 148 us where the
        scan takes about 1.6 ms: 256 envs, 24 beams, on a CPU)."""
        k_geom, k_site, k_xy = jax.random.split(key, 3)

        def nudge(k, x):
            return x + jax.random.uniform(k, x.shape, minval=-1e-4, maxval=1e-4)

        d = d.replace(geom_xpos=nudge(k_geom, d.geom_xpos), site_xpos=nudge(k_site, d.site_xpos))
        return d, nudge(k_xy, xy)

    def lidar_step(carry, key):
        d, xy = moved(*carry, key)
        ranges = jax.vmap(env.lidar)(d, xy)
        return d.replace(time=d.time + 1e-9 * jnp.sum(ranges)), xy

    pieces = {
        "auto-reset step": (lambda s, k: wrapped.step_batch(s, random_action(k)), state),
        "auto-reset step, every env reset": (
            lambda s, k: jax.vmap(wrapped.step)(s, random_action(k)),
            state,
        ),
        "env step (no reset)": (lambda s, k: jax.vmap(env.step)(s, random_action(k)), raw),
        "reset (layout + kinematics + lidar)": (
            lambda s, k: jax.vmap(env.reset)(jax.random.split(k, batch)),
            raw,
        ),
        f"physics: {env.cfg.n_substeps} x mjx.step": (
            lambda d, k: jax.lax.fori_loop(
                0,
                env.cfg.n_substeps,
                lambda _, d: jax.vmap(mjx.step, (None, 0))(m, d),
                random_ctrl(d, k),
            ),
            data,
        ),
        f"physics: {env.cfg.n_substeps} x mjx.step, one constant command": (
            lambda d, k: jax.lax.fori_loop(
                0, env.cfg.n_substeps, lambda _, d: jax.vmap(mjx.step, (None, 0))(m, d), d
            ),
            data.replace(ctrl=jnp.full_like(data.ctrl, top)),
        ),
        "physics: 1 x mjx.step": (
            lambda d, k: jax.vmap(mjx.step, (None, 0))(m, random_ctrl(d, k)),
            data,
        ),
        "physics: 1 x mjx.collision": (
            lambda c, k: (jax.vmap(mjx.collision, (None, 0))(m, moved(*c, k)[0]), c[1]),
            (data, obstacle_xy),
        ),
        f"lidar: {beams} x mjx.ray": (lidar_step, (data, obstacle_xy)),
        "(the two rows' moved poses alone)": (lambda c, k: moved(*c, k), (data, obstacle_xy)),
    }
    for name, (fn, carry) in pieces.items():
        yield (name, *_time(fn, carry, steps, repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--beams", type=int, nargs="+", default=[24])
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(hardware(f"scene {args.scene}", f"batch {args.batch}"))
    for beams in args.beams:
        print(f"\n{beams} beams\n")
        print("| piece | us per batched call | share of the auto-reset step | first run s |")
        print("|---|---|---|---|", flush=True)
        full = None
        for name, us, first_s in profile(args.scene, args.batch, beams, args.steps, args.repeats):
            full = full or us  # the auto-reset step comes first
            print(f"| {name} | {us:,.0f} | {us / full:.0%} | {first_s:.1f} |", flush=True)


if __name__ == "__main__":
    main()
