"""Whether changed physics settings play the same episodes as the reference, up to their ends.

    python benchmarks/physics_equivalence.py --scene dense --variant obstacle_contacts=True
    python benchmarks/physics_equivalence.py --reference solver_ls_iterations=8 \
        --variant solver_ls_iterations=6 --variant solver_ls_iterations=4

Each variant (`SceneConfig` fields as `KEY=VALUE`, applied on top of the reference's) starts
from the same layouts as the reference and takes the same uniformly random commands. While
neither episode has ended, the robot's joint positions, the collision distances and the
observations should agree to float rounding, and the episodes should end at the same step for
the same reason. (The step on which one ends is left out of the position columns: 0.4's
obstacle contacts, for one, only ever push within that step.) Prints a Markdown table with the
device named, beside a baseline: the reference started a micrometre aside, which shows how far
float rounding alone carries two runs apart.
"""

import argparse

import jax
import numpy as np
from common import hardware, overrides

import envs


def label(settings: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in settings.items()) or "the scene's defaults"


def rollout(
    scene: str, settings: dict, episodes: int, steps: int, seed: int, nudge: float = 0.0
) -> dict:
    """Per step and episode: qpos, the chassis's clearances, the observation, and how the
    episode stands. `nudge` moves each robot's start by that many metres along x."""
    env = envs.make(scene, **settings)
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
                "obs": state.obs,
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


def gap(ref: dict, other: dict, name: str) -> np.ndarray:
    """|difference| of `name` per step and episode over the steps where neither episode had
    ended, the step on which one ends excluded (0 elsewhere)."""
    t_ref, t_other = ending(ref)[0], ending(other)[0]
    last = np.where(t_ref < 0, t_other, np.where(t_other < 0, t_ref, np.minimum(t_ref, t_other)))
    steps = np.arange(ref[name].shape[0])[:, None]
    running = ((last < 0) | (steps < last))[..., None]
    return np.where(running, np.abs(ref[name] - other[name]), 0)


def compare(ref: dict, other: dict) -> dict[str, float]:
    """The differences of `gap`, and how the episodes ended."""
    (t_ref, how_ref), (t_other, how_other) = ending(ref), ending(other)
    qpos = gap(ref, other, "qpos").max(axis=(0, 2))
    same_end = (t_ref == t_other) & (how_ref == how_other)
    return {
        "episodes": qpos.size,
        "collided": int(np.sum(ref["collision"].any(0))),
        "same end": int(same_end.sum()),
        "qpos > 1 cm": int(np.sum(qpos > 0.01)),
        "qpos median": float(np.median(qpos)),
        "qpos 99%": float(np.quantile(qpos, 0.99)),
        "qpos max": float(qpos.max()),
        "clearance max": float(gap(ref, other, "clearance").max()),
        "obs max": float(gap(ref, other, "obs").max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="dynamic")
    parser.add_argument(
        "--reference",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="SceneConfig fields of the reference (default: the scene's own)",
    )
    parser.add_argument("--variant", nargs="+", action="append", required=True,
                        metavar="KEY=VALUE", help="SceneConfig fields changed from the "
                        "reference's; repeat for several variants")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=128)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--nudge", type=float, default=1e-6, help="the baseline's start offset in m"
    )
    args = parser.parse_args()
    reference = overrides(args.reference, envs.SceneConfig, "--reference", "SceneConfig")
    variants = [overrides(v, envs.SceneConfig, "--variant", "SceneConfig") for v in args.variant]
    print(hardware(f"scene {args.scene}", f"{args.episodes} episodes x {args.steps} steps",
                   f"seed {args.seed}", f"reference: {label(reference)}"))  # fmt: skip
    run = lambda settings, nudge=0.0: rollout(  # noqa: E731
        args.scene, settings, args.episodes, args.steps, args.seed, nudge
    )
    ref = run(reference)
    rows = {label(v): compare(ref, run(reference | v)) for v in variants}
    rows[f"reference started {args.nudge:g} m aside (rounding baseline)"] = compare(
        ref, run(reference, args.nudge)
    )
    header = next(iter(rows.values()))
    print("\n| variant | " + " | ".join(header) + " |\n|---|" + "---|" * len(header))
    for name, row in rows.items():
        cells = (f"{v:.1e}" if isinstance(v, float) else str(v) for v in row.values())
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nqpos: the largest |difference| of any joint position within an episode before it "
          "ended (m, quaternion units or rad): in how many episodes it passed 1 cm, its median "
          "and 99th percentile over episodes; clearance (m) and obs: the largest over all "
          "episodes; collided: the reference's episodes that ended in a collision; "
          "same end: episodes ending at the same step for the same reason (collision, success, "
          "or not within the steps). The wheels' hops on the floor amplify float rounding, so "
          "compare the change with the baseline, not with zero.")  # fmt: skip


if __name__ == "__main__":
    main()
