"""The faults a run survives: SIGTERM, a non-finite loss, a full disk, a corrupt checkpoint, a dying rank.

``docs/faults.md`` is the table of what each one keeps and what it loses; every row is a test in
``tests/test_faults.py``.

* **Checkpoint writes are atomic** (:class:`AtomicCheckpointIO`, the trainers' checkpoint plugin): a
  checkpoint is written to a temporary sibling, flushed to disk and renamed over its path. A write that
  fails (a full disk) removes the temporary file and leaves the previous ``last.ckpt`` as it was, and
  the run stops with :class:`CheckpointWriteError` naming the file.
* **SIGTERM in a trainer** (a cluster's pre-emption): Lightning notes the signal and stops after the
  current training step; :class:`PreemptionCheckpoint` writes ``last.ckpt`` at the end of that step, so
  that ``ckpt_path=.../last.ckpt`` resumes exactly where the run stopped. The command then exits with
  :data:`EXIT_SIGTERM` and one line that names the checkpoint.
* **The last step is kept** (:class:`FinalCheckpoint`): ``last.ckpt`` is written at the end of the run's
  last step, also when ``trainer.max_steps`` is not a multiple of the checkpoint interval.
* **SIGTERM in other commands**: :func:`sigterm_raises` turns the signal into :class:`Terminated`, so the
  clean-ups that remove partial output (``finally``, ``except BaseException``) run before the command
  exits with :data:`EXIT_SIGTERM` and one line.
* **A non-finite loss** (:class:`NonFiniteLoss`): the step is caught after its backward pass and before
  the optimizer changes any weight. ``action: stop`` ends the run with :class:`NonFiniteLossError`,
  which names the step, the loss terms that are not finite and the batch's takes; the checkpoints on
  disk are those of earlier, finite steps. ``action: skip`` drops the step's gradients instead (the
  weights stay as they were), logs it and goes on, up to ``max_skips`` steps.
* **A dying rank**: with the gloo backend, a rank whose process ends closes its connections, so the
  other ranks' next collective fails at once; :func:`peer_failure` turns that error into one line.
  Ranks agree on every stop decision above (one collective), so a fault on one rank never leaves
  the others waiting.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import threading
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import Callback, Checkpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from violin_lightning import utils
from violin_lightning.errors import CheckpointWriteError, NonFiniteLossError, Terminated

log = logging.getLogger(__name__)

#: Exit code of a command stopped by SIGTERM (128 + the signal's number, as a shell reports it).
EXIT_SIGTERM = 128 + int(signal.SIGTERM)
#: Exit code of a run stopped by a fault (a non-finite loss, a failed checkpoint write, a peer that died).
EXIT_FAULT = 1


# ------------------------------------------------------------------------------------------- SIGTERM

_deferred = threading.Event()


@contextlib.contextmanager
def sigterm_raises():
    """Within the block, SIGTERM raises :class:`Terminated` in the main thread (once; a second SIGTERM
    during the clean-up is ignored), except inside :func:`sigterm_deferred`. The previous handler is
    restored afterwards. Outside the main thread this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = threading.Event()

    def handler(signum, frame):
        if _deferred.is_set() or fired.is_set():
            return
        fired.set()
        raise Terminated(f"stopped by {signal.Signals(signum).name}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def sigterm_deferred():
    """Within the block the handler of :func:`sigterm_raises` does nothing: Lightning's own handler (which
    calls it after its own) notes the signal, and the trainer stops at the end of the current step."""
    _deferred.set()
    try:
        yield
    finally:
        _deferred.clear()


def model_checkpoint(trainer):
    """The trainer's first ``ModelCheckpoint`` (the one that writes ``last.ckpt``), or None."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    return next((c for c in trainer.callbacks if isinstance(c, ModelCheckpoint)), None)


def _checkpoint_dir(trainer) -> Path:
    cb = model_checkpoint(trainer)
    if cb is not None and cb.dirpath:
        return Path(cb.dirpath)
    return Path(trainer.default_root_dir) / "checkpoints"


def _newest(trainer) -> str:
    cb = model_checkpoint(trainer)
    return cb.last_model_path if cb is not None else ""


class PreemptionCheckpoint(Checkpoint):
    """On SIGTERM, write ``<checkpoint dir>/last.ckpt`` at the end of the training step that was running,
    the resumable state that ``ckpt_path=`` continues from exactly. A checkpoint callback, so Lightning
    runs it after the other callbacks (EMA included) have finished the step.

    A SIGTERM during validation stops the run at once (Lightning does not finish the validation); the
    newest checkpoint on disk is then the last periodic one (with the smoke and demo experiments, whose
    validation and checkpoint intervals line up, the step just before the validation), and the steps
    after it are lost. At fit start it removes the temporary files of checkpoint writes that a SIGKILL cut
    short."""

    def __init__(self, filename: str = "last.ckpt") -> None:
        self.filename = filename
        self.saved: tuple[Path, int] | None = None

    def on_fit_start(self, trainer, pl_module) -> None:
        # A write that SIGKILL (or a power cut) interrupted leaves its temporary file (AtomicCheckpointIO); the
        # checkpoint it was replacing is intact. The next run in that folder removes such files.
        folder = _checkpoint_dir(trainer)
        if trainer.is_global_zero and folder.is_dir():
            for tmp in folder.glob(".*.ckpt.*.tmp"):
                log.warning("removing %s, a checkpoint write that did not finish", tmp)
                tmp.unlink(missing_ok=True)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        stop = bool(trainer.received_sigterm)
        if trainer.world_size > 1:  # every rank takes part in the save, or none
            stop = trainer.strategy.reduce_boolean_decision(stop, all=False)
        if not stop or self.saved is not None:
            return
        self.saved = _write_last(trainer, self.filename)
        path = self.saved[0]
        log.warning("SIGTERM: wrote %s at step %d; resume with ckpt_path=%s", path, trainer.global_step, path)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        from lightning.pytorch.utilities.exceptions import SIGTERMException

        if isinstance(exception, SIGTERMException) and self.saved is None:
            last = _newest(trainer)
            log.warning("SIGTERM outside a training step (step %d): no checkpoint written; the newest is %s",
                        trainer.global_step, last or "none")  # fmt: skip


class FinalCheckpoint(Checkpoint):
    """Write ``<checkpoint dir>/last.ckpt`` at the end of a run's last training step (``trainer.max_steps``).

    Lightning's ``ModelCheckpoint`` writes ``last.ckpt`` with its periodic saves (``every_n_train_steps``,
    or after a validation) and, at the end of training, only if it never wrote one. A run whose
    ``max_steps`` is not a multiple of the interval would end with ``last.ckpt`` at its last periodic
    step and lose the steps after it (the demo's M, 2,100 steps with saves every 500, kept step 2,000).

    Written at the end of the last step, like :class:`PreemptionCheckpoint`'s, and not at the end of
    training, where ``EMAWeightAveraging`` has already copied the averaged weights over the live ones: the
    checkpoint keeps both, and ``ckpt_path=`` with a larger ``trainer.max_steps`` continues the run
    exactly. Nothing is written when ``ModelCheckpoint`` already saved that step. Every rank takes the
    same decision (the step and the saves are the same on all), so the save's collectives never wait."""

    def __init__(self, filename: str = "last.ckpt") -> None:
        self.filename = filename

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        step = int(trainer.global_step)
        if trainer.max_steps is None or trainer.max_steps < 1 or step < trainer.max_steps:
            return
        cb = model_checkpoint(trainer)
        if cb is None or not cb.save_last or getattr(cb, "_last_global_step_saved", None) == step:
            return
        path, _ = _write_last(trainer, self.filename)
        log.info("wrote %s at the last step, %d", path, step)


def _write_last(trainer, filename: str) -> tuple[Path, int]:
    """Write the trainer's resumable state to ``<checkpoint dir>/filename`` now; returns (path, step)."""
    path = _checkpoint_dir(trainer) / filename
    cb = model_checkpoint(trainer)
    if cb is not None and cb.save_last:
        cb.last_model_path = str(path)  # so that a resumed ModelCheckpoint keeps writing this file
    trainer.save_checkpoint(path)
    return path, int(trainer.global_step)


def preempted_message(trainer) -> str:
    """One line for a trainer stopped by SIGTERM: where it stopped and what to resume from."""
    cb = next((c for c in trainer.callbacks if isinstance(c, PreemptionCheckpoint)), None)
    if cb is not None and cb.saved is not None:
        path, step = cb.saved
        return f"stopped by SIGTERM after step {step}; wrote {path}: resume with ckpt_path={path}"
    step, last = int(trainer.global_step), _newest(trainer)
    if not last:
        return f"stopped by SIGTERM at step {step}, outside a training step; no checkpoint was written"
    saved = getattr(model_checkpoint(trainer), "_last_global_step_saved", None)
    lost = ("nothing is lost" if saved == step else
            f"it holds step {saved}, the "
            f"steps after it are lost" if saved is not None else "the steps after it are lost")
    return (f"stopped by SIGTERM after step {step}, during validation; the newest checkpoint is {last} ({lost}): "
            f"resume with ckpt_path={last}")


class OutputGuard:
    """The files matching ``patterns`` (globs) in ``folder``, as they were when the guard was made;
    :meth:`remove_written` removes those created or changed since (a command's partial output)."""

    def __init__(self, folder: Path, patterns: list[str]) -> None:
        self.folder, self.patterns = Path(folder), list(patterns)
        self.before = {p: self._sig(p) for p in self._files()}

    def _files(self) -> list[Path]:
        if not self.folder.is_dir():
            return []
        return sorted({p for pat in self.patterns for p in self.folder.glob(pat) if p.is_file()})

    @staticmethod
    def _sig(p: Path) -> tuple:
        st = p.stat()
        return st.st_ino, st.st_size, st.st_mtime_ns

    def remove_written(self) -> list[Path]:
        gone = [p for p in self._files() if self.before.get(p) != self._sig(p)]
        for p in gone:
            p.unlink(missing_ok=True)
        return gone


# ------------------------------------------------------------------------------------------- a full disk


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written through :func:`violin_lightning.utils.atomic_write`: a temporary sibling,
    flushed to disk, renamed over the path. A failed write leaves the previous file untouched and raises
    :class:`CheckpointWriteError` naming the file."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        path = Path(path)
        had = path.exists()

        def write(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                torch.save(checkpoint, fh)
                fh.flush()
                os.fsync(fh.fileno())

        try:
            utils.atomic_write(path, write)
        except OSError as err:
            kept = f"{path.name} still holds the previous checkpoint" if had else f"{path.name} was not written"
            raise CheckpointWriteError(f"writing checkpoint {path} failed ({err.strerror or err}); {kept}") from None


# ------------------------------------------------------------------------------------------- non-finite loss


def _logged_step_values(trainer) -> dict[str, float]:
    """The scalars ``training_step`` logged in the current step, by name (from Lightning's result
    collection; empty where it is not available)."""
    out: dict[str, float] = {}
    results = getattr(trainer, "_results", None)
    for rm in list((results or {}).values()):
        meta = getattr(rm, "meta", None)
        value = getattr(rm, "_forward_cache", None)
        if meta is not None and getattr(meta, "fx",
                                        None) == "training_step" and torch.is_tensor(value) and value.numel() == 1:
            out[meta.name] = float(value)
    return out


def _batch_takes(trainer, batch) -> list[str]:
    """``take (frame start)`` of every window in the batch, by name where the data module has names."""
    if not isinstance(batch, dict) or "take" not in batch:
        return []
    names = getattr(trainer.datamodule, "take_names", None) if trainer.datamodule is not None else None
    takes = [int(t) for t in torch.as_tensor(batch["take"]).reshape(-1).tolist()]
    starts = torch.as_tensor(batch["start"]).reshape(-1).tolist() if "start" in batch else [None] * len(takes)
    out = []
    for t, s in zip(takes, starts):
        name = names[t] if names is not None and 0 <= t < len(names) else f"take {t}"
        out.append(name if s is None else f"{name} (frame {int(s)})")
    return out


class NonFiniteLoss(Callback):
    """Catch a NaN or infinite training loss before the optimizer uses its gradients.

    Args:
        action: ``stop`` (raise :class:`NonFiniteLossError`; the checkpoints on disk are from earlier
            steps) or ``skip`` (drop the step's gradients, so the weights do not change, and go on).
        max_skips: with ``skip``, stop all the same after this many skipped steps in one run.
    """

    def __init__(self, action: str = "stop", max_skips: int = 10) -> None:
        if action not in ("stop", "skip"):
            raise ValueError(f"NonFiniteLoss: action must be stop or skip, got {action!r}")
        self.action, self.max_skips = action, int(max_skips)
        self.skipped: list[int] = []
        self._takes: list[str] = []
        self._bad: str | None = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._takes = _batch_takes(trainer, batch)

    def on_before_backward(self, trainer, pl_module, loss) -> None:
        if self._bad is None and not bool(torch.isfinite(loss.detach()).all()):
            self._bad = self._describe(trainer, loss)

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        bad = self._bad is not None
        if trainer.world_size > 1:  # every rank stops, or skips, together
            bad = trainer.strategy.reduce_boolean_decision(bad, all=False)
        if not bad:
            return
        what = self._bad or f"another rank's loss at step {trainer.global_step} is not finite"
        self._bad = None
        if self.action == "skip" and len(self.skipped) < self.max_skips:
            for group in optimizer.param_groups:
                for p in group["params"]:
                    p.grad = None
            self.skipped.append(int(trainer.global_step))
            log.warning("%s; step skipped (%d so far)", what, len(self.skipped))
            return
        last = _newest(trainer)
        kept = (f"the newest checkpoint, of an "
                f"earlier step, is {last}" if last else "no checkpoint was written before it")
        hint = (f"{len(self.skipped)} steps were skipped before it "
                f"(max_skips={self.max_skips})" if self.action == "skip"
                else "callbacks.nonfinite.action=skip skips such steps instead")  # fmt: skip
        raise NonFiniteLossError(f"{what}; the run stopped before the optimizer step; {kept}; {hint}")

    def _describe(self, trainer, loss) -> str:
        values = _logged_step_values(trainer)
        terms = {k.removeprefix("train/"): v for k, v in values.items() if k.startswith("train/loss")}
        bad = [k for k, v in terms.items() if not math.isfinite(v) and k != "loss"] or ["loss"]
        shown = (", ".join(f"{k} = {terms[k]:g}" for k in bad if k in terms)
                 or f"loss = {float(loss.detach().float().sum()):g}")
        rank = f" on rank {trainer.global_rank}" if trainer.world_size > 1 else ""
        takes = ", ".join(self._takes) if self._takes else "unknown"
        return (f"non-finite loss at step {trainer.global_step}{rank}: {shown} (term: {', '.join(bad)}); the "
                f"batch's takes: {takes}")

    def state_dict(self) -> dict[str, Any]:
        return {"skipped": list(self.skipped)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.skipped = [int(s) for s in state_dict.get("skipped", [])]


# ------------------------------------------------------------------------------------------- a dying rank

#: What a collective says when another rank's process has gone (gloo) or stopped answering.
_PEER_GONE = ("Connection closed by peer", "Connection reset by peer", "Broken pipe", "Timed out waiting",
              "timed out", "NCCL communicator was aborted")  # fmt: skip


def peer_failure(err: BaseException) -> str | None:
    """One line for a collective that failed because another rank died or hung; None for other errors."""
    if not isinstance(err, RuntimeError):
        return None
    msg = " ".join(str(err).split())
    found = next((s for s in _PEER_GONE if s in msg), None)
    if found is None:
        return None
    dist = torch.distributed
    if dist.is_available() and dist.is_initialized():
        rank, world = dist.get_rank(), dist.get_world_size()
    else:
        rank, world = os.environ.get("RANK", os.environ.get("LOCAL_RANK", "?")), os.environ.get("WORLD_SIZE")
    of = f" of {world}" if world else ""
    return (f"rank {rank}{of} stopped: another rank ended or stopped answering during a collective ({found}); "
            "that rank's output has the cause")
