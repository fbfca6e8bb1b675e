"""The training state keeps its types through init, prefill and every iteration.

A leaf whose dtype or weak type changes after the first iteration (a Python float turned
into a jax array, say) makes the jitted train_iteration compile a second time, silently:
each run would pay the whole MJX compile twice. jax.eval_shape traces without compiling.
"""

import jax
import pytest

from adasac_jax import trainer
from adasac_jax.algorithms import ALGORITHMS


def types(tree):
    leaves, treedef = jax.tree.flatten(tree)
    return treedef, [(x.shape, x.dtype, x.weak_type) for x in leaves]


def changed(before, after):
    paths = jax.tree_util.tree_flatten_with_path(before)[0]
    return [
        f"{jax.tree_util.keystr(path)}: {b} -> {a}"
        for (path, _), b, a in zip(paths, types(before)[1], types(after)[1], strict=True)
        if a != b
    ]


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_state_types_stable(algo):
    cfg = trainer.resolve(trainer.TrainArgs(algo=algo, scene="empty", preset="smoke"))
    _, init, prefill, iterate = trainer.compiled_program(cfg)
    initial = jax.eval_shape(init, jax.random.PRNGKey(0))
    filled = jax.eval_shape(prefill, initial)
    iterated, _ = jax.eval_shape(iterate, filled)
    assert types(filled)[0] == types(initial)[0] == types(iterated)[0]
    assert changed(initial, filled) == []
    assert changed(filled, iterated) == []
