"""Stability test for the physics substep: the same episodes (same layouts, same actions) at
several `sim_dt`, compared with the finest one.

    python benchmarks/substep_stability.py                       # 8 / 4 / 2 / 1 substeps
    python benchmarks/substep_stability.py --episodes 256 --sim-dts 0.0125 0.025 0.05

Each episode runs without auto-reset for `--steps` control steps of smooth random commands
(a random walk in the action space, so the robot drives, turns and hits things); the table
gives, per `sim_dt`: the robot's position error against the reference (mean and max over
episodes and steps, while both runs are still in their episode), the share of episodes whose
outcome (success / collision / timeout) and end step match the reference, the largest
penetration depth seen (contact distance < 0), and env steps per second at this batch
(compile excluded). A substep is safe when it changes neither outcomes nor trajectories
beyond what the reward could notice (centimetres).
"""

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs


def run(scene: str, sim_dt: float, episodes: int, steps: int, seed: int) -> dict:
    env = envs.make(scene, sim_dt=sim_dt)
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)

    @jax.jit
    def rollout(keys):
        state = jax.vmap(env.reset)(keys)

        def body(carry, key):
            state, action, alive, end = carry
            action = jnp.clip(action + 0.3 * jax.random.normal(key, action.shape), -1, 1)
            nxt = jax.vmap(env.step)(state, action)
            xy = jax.vmap(lambda d: env.robot_pose(d)[0])(nxt.pipeline_state)
            depth = jnp.min(nxt.pipeline_state._impl.contact.dist, axis=-1, initial=0.0)
            end = jnp.where(alive & nxt.done, jnp.argmax(jnp.stack([
                nxt.metrics["success"], nxt.metrics["collision"], nxt.metrics["timeout"]
            ]), axis=0), end)  # fmt: skip
            out = (xy, alive, depth)
            return (nxt, action, alive & ~nxt.done, end), out

        action = jnp.zeros((episodes, 2))
        alive = jnp.ones(episodes, bool)
        end = jnp.full(episodes, -1)
        step_keys = jax.random.split(jax.random.PRNGKey(seed + 1), steps)
        (_, _, _, end), (xy, alive_before, depth) = jax.lax.scan(
            body, (state, action, alive, end), step_keys
        )
        return xy, alive_before, depth, end

    result = jax.block_until_ready(rollout(keys))
    tic = time.perf_counter()
    jax.block_until_ready(rollout(keys))
    sps = episodes * steps / (time.perf_counter() - tic)
    xy, alive, depth, end = (np.asarray(x) for x in result)
    return {"xy": xy, "alive": alive, "depth": depth, "end": end, "sps": sps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--sim-dts", type=float, nargs="+", default=[0.0125, 0.025, 0.05, 0.1])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}, host: "
          f"{platform.processor() or platform.machine()}, jax {jax.__version__}, scene "
          f"{args.scene}, {args.episodes} episodes x {args.steps} control steps of 0.1 s, "
          f"reference sim_dt {min(args.sim_dts)}")  # fmt: skip
    runs = {dt: run(args.scene, dt, args.episodes, args.steps, args.seed) for dt in args.sim_dts}
    ref = runs[min(args.sim_dts)]
    print("| sim_dt | substeps | mean pos. error m | max pos. error m | same outcome | "
          "same end step | deepest penetration m | env steps/s |\n|" + "---|" * 8)  # fmt: skip
    for dt, r in sorted(runs.items()):
        both = ref["alive"] & r["alive"]
        err = np.linalg.norm(r["xy"] - ref["xy"], axis=-1)[both]
        same_outcome = np.mean(r["end"] == ref["end"])  # -1: still running at the end
        ref_len, len_ = ref["alive"].sum(0), r["alive"].sum(0)
        print(f"| {dt} | {round(0.1 / dt)} | {err.mean():.4f} | {err.max():.4f} | "
              f"{same_outcome:.1%} | {np.mean(ref_len == len_):.1%} | "
              f"{-min(0.0, r['depth'].min()):.4f} | {r['sps']:,.0f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
