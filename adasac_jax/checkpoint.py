"""Full-state checkpoints with orbax, written atomically (temporary folder, then rename)."""

from __future__ import annotations

import pathlib

import jax
import orbax.checkpoint as ocp


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or does not match the run."""


class WriteError(CheckpointError):
    """A file of a run (a checkpoint, the policy, a log) could not be written, for example on
    a full disk; what was written before it is intact."""


def describe(err: BaseException) -> str:
    """An error in a few words: an OSError's reason ("No space left on device"), else its
    type and message."""
    while not isinstance(err, OSError) and err.__cause__ is not None:
        err = err.__cause__
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return f"{type(err).__name__}: {err}"


def _pack(tree) -> dict:
    """The non-empty leaves of `tree` keyed by position (orbax cannot write zero-size arrays,
    which MJX data holds for the model parts a scene lacks)."""
    return {f"{i:05d}": x for i, x in enumerate(jax.tree.leaves(tree)) if x.size}


def _unpack(template, packed: dict):
    leaves, treedef = jax.tree.flatten(template)
    restored = [packed.get(f"{i:05d}", x) if x.size else x for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, restored)


def _abstract(tree) -> dict:
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, _pack(tree))


def _has_buffer(state) -> bool:
    return getattr(state, "buffer", None) is not None


def _without_buffer(state):
    return state.replace(buffer=None) if _has_buffer(state) else state


class Checkpointer:
    """Saves and restores one run's training state under `RUN_DIR/checkpoints/<iteration>`.

    An off-policy state's replay buffer is saved beside the rest unless `with_buffer` is False
    (then a resumed run refills it); on-policy states have none. Orbax commits a checkpoint
    only once every file is written, so a process killed mid-save leaves the previous
    checkpoint as the latest.
    """

    def __init__(self, run_dir: str | pathlib.Path, max_to_keep: int = 3, with_buffer: bool = True):
        self.directory = pathlib.Path(run_dir).absolute() / "checkpoints"
        self.with_buffer = with_buffer
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=True, enable_async_checkpointing=False
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def reload(self) -> None:
        """Reads the checkpoint folder again (after checkpoints were moved by hand)."""
        self._manager.reload()

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def save(self, step: int, state) -> None:
        items = {"state": ocp.args.StandardSave(_pack(_without_buffer(state)))}
        if self.with_buffer and _has_buffer(state):
            items["buffer"] = ocp.args.StandardSave(_pack(state.buffer))
        try:
            self._manager.save(step, args=ocp.args.Composite(**items), force=True)
            self._manager.wait_until_finished()
        except Exception as err:  # orbax passes the file system's errors on, often wrapped
            raise WriteError(
                f"cannot write checkpoint {step} in {self.directory} ({describe(err)}); the "
                "checkpoints before it are kept"
            ) from err

    def restore(self, template, step: int | None = None):
        """Restores into the structure of `template` (a freshly initialised state).

        Returns (state, restored_buffer: bool).
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint found in {self.directory}")
        items = {"state": ocp.args.StandardRestore(_abstract(_without_buffer(template)))}
        has_buffer = (
            self.with_buffer
            and _has_buffer(template)
            and (self.directory / str(step) / "buffer").is_dir()
        )
        if has_buffer:
            items["buffer"] = ocp.args.StandardRestore(_abstract(template.buffer))
        try:
            restored = self._manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as err:  # orbax raises many types for a damaged checkpoint
            raise CheckpointError(
                f"checkpoint {self.directory / str(step)} is corrupt or does not match this "
                f"run ({type(err).__name__})"
            ) from err
        state = _unpack(_without_buffer(template), restored["state"])
        if not _has_buffer(template):
            return state, False
        buffer = _unpack(template.buffer, restored["buffer"]) if has_buffer else template.buffer
        return state.replace(buffer=buffer), has_buffer

    def close(self) -> None:
        self._manager.close()
