"""Same physics with and without the chassis's obstacle contacts, up to the first collision.

    python benchmarks/contacts_equivalence.py                    # dense scene, 128 episodes
    python benchmarks/contacts_equivalence.py --scene dynamic --episodes 512 --steps 200

0.4 took the chassis's contacts with walls and obstacles out of the physics: a contact with
negative distance ends the episode at the end of that control step, so those forces could only
act within an episode's last step. This script checks that claim. Both versions of the scene
start from the same layouts and take the same random actions; while neither episode has ended,
the robot's joint positions and the collision distances must agree to float rounding, and the
episodes must end at the same step for the same reason. Prints a Markdown table with the device
named, beside a baseline: the same scene started a micrometre aside, which shows how far float
rounding alone carries the two apart.
"""

import argparse
import platform

import jax
import numpy as np

import envs


def rollout(
    scene: str, contacts: bool, episodes: int, steps: int, seed: int, nudge: float = 0.0
) -> dict:
    """Per step and episode: qpos, the chassis's clearances, and how the episode stands.
    `nudge` moves each robot's start by that many metres along x."""
    env = envs.make(scene, obstacle_contacts=contacts)
    ids = env.ids
    key_reset, key_actions = jax.random.split(jax.random.PRNGKey(seed))
    actions = jax.random.uniform(key_actions, (steps, episodes, 2), minval=-1, maxval=1)

    def clearance(state):
        return env.chassis_clearance(state.pipeline_state, state.info["obstacle_xy"])

    @jax.jit
    def run(keys, actions):
        def body(state, action):
            state = jax.vmap(env.step)(state, action)
            return state, {
                "qpos": state.pipeline_state.qpos,
                "clearance": jax.vmap(clearance)(state),
                "collision": state.metrics["collision"] > 0,
                "success": state.metrics["success"] > 0,
            }

        state = jax.vmap(env.reset)(keys)
        data = state.pipeline_state
        data = data.replace(qpos=data.qpos.at[:, ids.root_qpos].add(nudge))
        return jax.lax.scan(body, state.replace(pipeline_state=data), actions)[1]

    return jax.device_get(run(jax.random.split(key_reset, episodes), actions))


def ending(r: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: the step it ended on (-1: not within the steps) and how (0: not, 1: success,
    2: collision)."""
    ends = r["collision"] | r["success"]
    step = np.where(ends.any(0), ends.argmax(0), -1)
    collided = r["collision"][np.maximum(step, 0), np.arange(step.size)]
    return step, np.where(step < 0, 0, 1 + collided)


def compare(off: dict, on: dict) -> dict[str, float]:
    """Differences over the steps where neither episode had ended, the step on which one ends
    (where the contact forces may differ) excluded."""
    (t_off, how_off), (t_on, how_on) = ending(off), ending(on)
    last = np.where(t_off < 0, t_on, np.where(t_on < 0, t_off, np.minimum(t_off, t_on)))
    steps = np.arange(off["qpos"].shape[0])[:, None]
    running = (last < 0) | (steps < last)
    qpos = np.where(running[..., None], np.abs(off["qpos"] - on["qpos"]), 0).max(axis=(0, 2))
    gap = np.where(running[..., None], np.abs(off["clearance"] - on["clearance"]), 0).max()
    same_end = (t_off == t_on) & (how_off == how_on)
    return {
        "episodes": qpos.size,
        "collided": int(np.sum(off["collision"].any(0))),
        "same end": int(same_end.sum()),
        "qpos > 1 cm": int(np.sum(qpos > 0.01)),
        "qpos median": float(np.median(qpos)),
        "qpos 99%": float(np.quantile(qpos, 0.99)),
        "qpos max": float(qpos.max()),
        "clearance max": float(gap),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dense")
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--nudge", type=float, default=1e-6, help="the baseline's start offset in m"
    )
    args = parser.parse_args()
    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}, host: "
          f"{platform.processor() or platform.machine()}, jax {jax.__version__}, "
          f"scene {args.scene}, {args.episodes} episodes x {args.steps} steps, "
          f"seed {args.seed}")  # fmt: skip
    run = lambda contacts, nudge=0.0: rollout(  # noqa: E731
        args.scene, contacts, args.episodes, args.steps, args.seed, nudge
    )
    off = run(False)
    rows = {
        "contacts off vs on (the change)": compare(off, run(True)),
        f"off vs off started {args.nudge:g} m aside (rounding baseline)": compare(
            off, run(False, args.nudge)
        ),
    }
    header = next(iter(rows.values()))
    print("\n| comparison | " + " | ".join(header) + " |\n|---|" + "---|" * len(header))
    for name, row in rows.items():
        cells = (f"{v:.1e}" if isinstance(v, float) else str(v) for v in row.values())
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nqpos: the largest |difference| of any joint position within an episode before it "
          "ended (m, quaternion units or rad): in how many episodes it passed 1 cm, its median "
          "and 99th percentile over episodes; clearance: the largest over all episodes, in m; "
          "same end: episodes ending at the same step for the same reason (collision, success, "
          "or not within the steps). The wheels' hops on the floor amplify float rounding, so "
          "compare the change with the baseline, not with zero.")  # fmt: skip


if __name__ == "__main__":
    main()
