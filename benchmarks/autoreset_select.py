"""Before/after of the AutoReset change: selecting only the integration state of mjx.Data
(envs.wrappers.STATE_FIELDS) against selecting every array, in one process, interleaved.

    python benchmarks/autoreset_select.py            # 256 envs, 24 beams, dynamic scene
"""

import time

import jax
import jax.numpy as jnp
from common import hardware

import envs
from envs import wrappers


class FullSelect(wrappers.AutoReset):
    """The select before commit 59f56c9: every array of mjx.Data (XLA merges the repeated
    step and reset with the ones inside super().step, so only the select is added)."""

    def step(self, state, action):
        out = super().step(state, action)
        # recompute the full-tree pick as the old code did
        nxt = self.env.step(state, action)
        rng, reset_key = jax.random.split(nxt.info["rng"])
        fresh = self.env.reset(reset_key)
        full = jax.tree.map(
            lambda a, b: jnp.where(nxt.done, a, b), fresh.pipeline_state, nxt.pipeline_state
        )
        return out.replace(pipeline_state=full)


B = 256


def measure(env) -> float:
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), B))

    @jax.jit
    def roll(s, k):
        def body(s, k):
            action = jax.random.uniform(k, (B, 2), minval=-1, maxval=1)
            return jax.vmap(env.step)(s, action), None

        return jax.lax.scan(body, s, jax.random.split(k, 50))[0]

    s = jax.block_until_ready(roll(state, jax.random.PRNGKey(1)))
    tic = time.perf_counter()
    for i in range(3):
        s = roll(s, jax.random.PRNGKey(2 + i))
    jax.block_until_ready(s)
    return B * 150 / (time.perf_counter() - tic)


if __name__ == "__main__":
    print(hardware(f"{B} envs", "24 beams", "scene dynamic"))
    print("| AutoReset selects | env steps/s |\n|---|---|")
    for name, cls in [("state fields", wrappers.AutoReset), ("all of mjx.Data", FullSelect)] * 2:
        print(f"| {name} | {measure(cls(envs.make('dynamic'))):,.0f} |", flush=True)
