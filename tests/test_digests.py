"""Recorded digests of one short run of every algorithm name: the policy bytes, every logged
metric (timings aside) and every final test episode must equal those in tests/digests.json.

A change meant to keep training as it is (a refactor, another layout of the compiled
programs) is checked by this test bit for bit. Float results depend on the processor's
instruction set and on the versions of jax, jaxlib and mujoco, so the digests are compared
only on the machine kind they were recorded on (`machine` in digests.json); elsewhere the test
is skipped and says why. After a change meant to alter training, record them again, on
purpose, and say so in the commit:

    python tests/test_digests.py --record
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import platform
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
if __name__ == "__main__":  # run as a script: train.py's JAX settings, before JAX starts
    sys.path.insert(0, str(ROOT))
    from adasac_jax import runtime

    runtime.apply_defaults()

import jax  # noqa: E402

from adasac_jax.algorithms import ALGORITHMS  # noqa: E402
from adasac_jax.config import TrainArgs  # noqa: E402
from adasac_jax.metrics import read_metrics  # noqa: E402
from adasac_jax.trainer import train  # noqa: E402

DIGESTS = pathlib.Path(__file__).with_name("digests.json")
RUN = dict(
    scene="empty", preset="smoke", eval_episodes=8, progress=False, total_env_steps=800,
    eval_every=2, validation_episodes=8, checkpoint_every=100,
)  # fmt: skip
"""One short run per algorithm: prefill, several iterations with updates, two periodic
validations and the final tests (the test and validation evaluators share one program)."""
VOLATILE = ("wall_time", "env_steps_per_s")
"""Logged values that measure the machine, not the training."""


def machine() -> str:
    """What float results depend on: processor, its vector extensions, library versions."""
    import jaxlib
    import mujoco

    model, flags = platform.processor() or platform.machine(), []
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    if cpuinfo.exists():
        lines = cpuinfo.read_text().splitlines()
        model = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")),
                     model)  # fmt: skip
        words = next((ln.split(":", 1)[1].split() for ln in lines if ln.startswith("flags")), [])
        flags = sorted(w for w in words if w.startswith(("avx", "fma", "sse4", "f16c", "amx")))
    versions = f"jax {jax.__version__}, jaxlib {jaxlib.__version__}, mujoco {mujoco.__version__}"
    return f"{platform.machine()} {model} [{' '.join(flags)}], {jax.default_backend()}, {versions}"


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def run_digests(algo: str, out: pathlib.Path) -> dict[str, str]:
    """Trains the short run of `algo` under `out` and returns its three digests."""
    train(TrainArgs(algo=algo, out=str(out), name=algo, **RUN))
    run = out / algo
    rows = [{k: v for k, v in r.items() if k not in VOLATILE} for r in read_metrics(run)]
    return {
        "policy": _sha((run / "policy.msgpack").read_bytes()),
        "metrics": _sha(json.dumps(rows, sort_keys=True).encode()),
        "test_episodes": _sha((run / "test_episodes.json").read_bytes()),
    }


def recorded() -> dict:
    return json.loads(DIGESTS.read_text())


@pytest.fixture(scope="module")
def expected():
    saved = recorded()
    here = machine()
    if saved["machine"] != here:
        pytest.skip(f"digests recorded on {saved['machine']}; this machine is {here}")
    return saved["digests"]


def test_every_algorithm_has_a_recorded_digest():
    assert sorted(recorded()["digests"]) == sorted(ALGORITHMS)


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_a_short_run_reproduces_its_recorded_digests(algo, expected, tmp_path):
    got = run_digests(algo, tmp_path)
    differ = [part for part in got if got[part] != expected[algo][part]]
    assert not differ, f"{algo}: {', '.join(differ)} differ from tests/digests.json"


if __name__ == "__main__":
    import tempfile

    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/test_digests.py --record")
    with tempfile.TemporaryDirectory() as tmp:
        digests = {a: run_digests(a, pathlib.Path(tmp)) for a in ALGORITHMS}
    DIGESTS.write_text(json.dumps({"machine": machine(), "digests": digests}, indent=2) + "\n")
    print(f"wrote {DIGESTS}")
