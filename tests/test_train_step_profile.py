"""benchmarks/train_step_profile.py's derived lines: the update's slope, collect's work beyond
the env step and the remainder are the right differences of the timed rows."""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "benchmarks"))
import train_step_profile  # noqa: E402

COLLECT = "act + collect (env step, buffer write, statistics)"


def rows(**training):
    return {"act + env step": 4000.0, COLLECT: 5500.0, **training}


def test_slope_collect_and_rest():
    derived = train_step_profile.derive(
        rows(**{"training step, 4 updates": 6700.0, "training step, 1 update": 5800.0})
    )
    assert derived["buffer write + statistics (collect - act - env step)"] == 1500.0
    assert derived["one update (slope of the training rows)"] == pytest.approx(300.0)
    assert derived["4 updates (the slope x 4)"] == pytest.approx(1200.0)
    # 6700 - 5500 - 4 * 300
    assert derived["the rest (training step - act - collect - updates)"] == pytest.approx(0.0)


def test_train_py_program_against_the_training_step():
    derived = train_step_profile.derive(
        rows(
            **{
                "training step, 4 updates": 6700.0,
                "training step, 1 update": 5800.0,
                train_step_profile.TRAIN_PY: 8100.0,
            }
        )
    )
    # against the preset's updates (the first training row), not the one-update row
    assert derived["train.py's program - the training step"] == pytest.approx(1400.0)


def test_one_training_row_has_no_slope():
    derived = train_step_profile.derive(rows(**{"training step, 1 update": 5800.0}))
    assert list(derived) == ["buffer write + statistics (collect - act - env step)"]
