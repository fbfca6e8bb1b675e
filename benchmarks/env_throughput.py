"""Env steps per second of a navigation scene vs batch size and lidar beams.

    python benchmarks/env_throughput.py                       # default scene, this device
    python benchmarks/env_throughput.py --batches 1024 16384 65536 --beams 24 64 360
    python benchmarks/env_throughput.py --obstacle-contacts off on  # the 0.4 change, same run

Random actions, auto-reset on, one jitted lax.scan of `--steps` batched steps per measurement
(compile excluded, timed over `--repeats` calls after one warm-up). Prints a Markdown table
with the device named.
"""

import argparse
import platform
import time

import jax

import envs


def measure(
    scene: str, batch: int, beams: int, steps: int, repeats: int, contacts: bool
) -> tuple[float, float]:
    env = envs.AutoReset(envs.make(scene, num_lidar_beams=beams, obstacle_contacts=contacts))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))

    @jax.jit
    def rollout(state, key):
        def body(state, key):
            action = jax.random.uniform(key, (batch, 2), minval=-1, maxval=1)
            return jax.vmap(env.step)(state, action), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    tic = time.perf_counter()
    state = jax.block_until_ready(rollout(state, jax.random.PRNGKey(1)))
    compile_s = time.perf_counter() - tic
    tic = time.perf_counter()
    for i in range(repeats):
        state = rollout(state, jax.random.PRNGKey(2 + i))
    jax.block_until_ready(state)
    return batch * steps * repeats / (time.perf_counter() - tic), compile_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16, 256, 1024, 4096])
    parser.add_argument("--beams", type=int, nargs="+", default=[24, 64, 360])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--obstacle-contacts", nargs="+", choices=["off", "on"], default=["off"],
                        help="simulate the chassis's contacts with walls and obstacles "
                        "(on: as before 0.4)")  # fmt: skip
    args = parser.parse_args()
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} x{jax.device_count()}, host: "
          f"{platform.processor() or platform.machine()}, jax {jax.__version__}, "
          f"scene {args.scene}")  # fmt: skip
    print("| obstacle contacts | beams | batch | env steps/s | compile s |\n|---|---|---|---|---|")
    for contacts in args.obstacle_contacts:
        for beams in args.beams:
            for batch in args.batches:
                sps, compile_s = measure(
                    args.scene, batch, beams, args.steps, args.repeats, contacts == "on"
                )
                print(
                    f"| {contacts} | {beams} | {batch} | {sps:,.0f} | {compile_s:.1f} |", flush=True
                )


if __name__ == "__main__":
    main()
