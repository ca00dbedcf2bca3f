"""A and the judge A, borrowed by M: :class:`BorrowsAudioGenerator`, the mix-in of
:class:`~violin_lightning.models.motion.module.MotionDiffusionModule` that holds them.

A is loaded from ``a_checkpoint`` with ``AudioGeneratorModule.load_frozen`` at fit start (``setup("fit")``) when
it is needed: for ARD in validation (``compute_ard=True``, for every λ), when ``lambda_ard > 0``, or when a
callback will need it later (a callback attribute ``requires_audio_generator`` that is True, or else a
``lambda_ard`` attribute > 0, as TwoPhaseFineTuning has). A run with ``compute_ard=False`` and λ = 0 never loads
it. A missing checkpoint is a ``FileNotFoundError`` that says to run ``make train-a``. A's layout (joints, rows,
pitch range, fps) is checked against M's with a clear error, and the file's sha256 is recorded
(``hparams.a_sha256`` and ``checkpoint["audio_generator_ref"]``); a different file at the same path is refused
at fit start.

A is held as a *borrowed* module: it moves with M's device and dtype (``_apply`` is forwarded to it) and is
always in eval mode with ``requires_grad=False``, but it is deliberately *not* a registered child of M. So it is
not in ``M.parameters()`` (never in the optimizer), not in ``M.state_dict()`` (never in M's checkpoints;
``on_save_checkpoint`` also strips any stray A keys), and, crucially, not seen by Lightning's
``EMAWeightAveraging``: that callback zips ``parameters()``/``buffers()`` of M with its averaged copy, so a
registered A would be "averaged" into a copy that drifts by float rounding every update (``d·x + (1-d)·x != x``)
and the drifted copy would be swapped in for validation and copied back into M at the end of training. On load,
A is restored from its own file (``a_checkpoint``), never from M's checkpoint.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

from torch import nn

from violin_lightning.checkpoint_io import file_sha256

log = logging.getLogger(__name__)

#: Key of the A an M was trained with (path and sha256) in M's checkpoints.
A_REF_KEY = "audio_generator_ref"
#: Prefixes of A's keys, stripped from any state dict M saves.
_A_PREFIXES = ("audio_generator.", "_audio_generator.", "a_model.")


def _strip_a(state: dict | None) -> None:
    """Remove A's keys (:data:`_A_PREFIXES`) from a state dict M saves or loads."""
    if state is None:
        return
    for k in [k for k in state if k.startswith(_A_PREFIXES)]:
        del state[k]


class BorrowsAudioGenerator:
    """The borrowed A (``audio_generator``) and judge A of M: never submodules, states or checkpoint keys,
    always frozen, moved with M. Needs ``hparams`` (``a_checkpoint``, ``a_sha256``, ``compute_ard``),
    ``lambda_ard``, ``layout()`` and ``net.out`` of the class it is mixed into."""

    @property
    def audio_generator(self):
        """The frozen A (``AudioGeneratorModule``) or None if not loaded."""
        return self._audio_generator

    def _needs_a(self) -> bool:
        if self.hparams.compute_ard or self.lambda_ard > 0:
            return True
        trainer = self._trainer
        if trainer is not None:
            for cb in trainer.callbacks:
                # A callback that will set λ_ARD > 0 later (TwoPhaseFineTuning) needs A from the start.
                req = getattr(cb, "requires_audio_generator", None)
                if req is None:
                    lam = getattr(cb, "lambda_ard", 0.0)
                    req = isinstance(lam, (int, float)) and lam > 0
                if req:
                    return True
        return False

    def set_audio_generator(self, a: nn.Module) -> None:
        """Borrow an already loaded A (frozen here: eval mode, ``requires_grad=False``), moved to M's
        device and dtype. Its layout is checked against :meth:`layout` when A has ``check_compatible``."""
        if hasattr(a, "check_compatible"):
            a.check_compatible(self.layout(), what="M (MotionDiffusionModule)")
        a.eval()
        for p in a.parameters():
            p.requires_grad_(False)
        ref = self.net.out.weight
        a.to(device=ref.device, dtype=ref.dtype)
        object.__setattr__(self, "_audio_generator", a)

    def load_audio_generator(self, path: str | Path | None = None):
        """Load A from ``path`` (default ``hparams.a_checkpoint``) with ``AudioGeneratorModule.load_frozen``,
        check its layout and file hash, borrow it and return it."""
        path = self.hparams.a_checkpoint if path is None else str(path)
        hint = (
            "train A first with `make train-a` (it writes runs/a/latest.ckpt) and set model.a_checkpoint, "
            "or run with model.compute_ard=false and lambda_ard=0, which does not need A"
        )
        if path is None:
            raise FileNotFoundError(
                "MotionDiffusionModule needs the audio generator A (ARD is computed: compute_ard=True or "
                f"lambda_ard > 0) but model.a_checkpoint is not set; {hint}"
            )
        if not Path(path).is_file():
            raise FileNotFoundError(f"A checkpoint {path} (model.a_checkpoint) does not exist; {hint}")
        sha = file_sha256(path)
        expected = self.hparams.a_sha256
        if expected is not None and expected != sha:
            raise ValueError(
                f"A checkpoint {path} has sha256 {sha[:12]}… but this M was trained against A with sha256 "
                f"{expected[:12]}…; point model.a_checkpoint at the original file, or start a new run "
                "(model.a_sha256=null) to train against this A"
            )
        from violin_lightning.models.audio_generator import AudioGeneratorModule

        a = AudioGeneratorModule.load_frozen(path, map_location="cpu", layout=self.layout())
        self.set_audio_generator(a)
        self.hparams.a_checkpoint = str(path)
        self.hparams.a_sha256 = sha
        log.info("M uses A from %s (sha256 %s)", path, sha)
        return a

    def _require_a(self):
        if self._audio_generator is None:
            self.load_audio_generator()
        return self._audio_generator

    def _borrowed(self) -> list[nn.Module]:
        return [m for m in (self.__dict__.get("_audio_generator"), self.__dict__.get("_judge")) if m is not None]

    def _apply(self, fn, recurse: bool = True):
        # Forward device/dtype moves to the borrowed A's, so that they move with M.
        super()._apply(fn, recurse)
        for a in self._borrowed():
            a._apply(fn, recurse)
            a.to(device=self.net.out.weight.device)  # updates Lightning's device bookkeeping of A (no copy)
        return self

    def train(self, mode: bool = True):
        super().train(mode)
        for a in self._borrowed():
            a.eval()  # A stays in eval mode whatever train() is called with
        return self

    def set_judge(self, judge: nn.Module | None) -> None:
        """Borrow a second A (another seed) that scores ``ard_judge`` in validation and test; like A it
        is never a submodule, a state or in M's checkpoints."""
        if judge is not None:
            judge.eval()
            for p in judge.parameters():
                p.requires_grad_(False)
        object.__setattr__(self, "_judge", judge)

    def save_a_reference(self, checkpoint: dict) -> None:
        """Strip A's keys from a checkpoint M saves and record the A it uses (path and sha256).
        EMAWeightAveraging's own ``on_save_checkpoint`` runs first and may have moved the live weights to
        ``current_model_state``; A is stripped from both."""
        _strip_a(checkpoint.get("state_dict"))
        _strip_a(checkpoint.get("current_model_state"))
        checkpoint[A_REF_KEY] = {"path": self.hparams.a_checkpoint, "sha256": self.hparams.a_sha256}

    def load_a_reference(self, checkpoint: dict) -> None:
        """Drop any stray A keys of a checkpoint M loads; compare the A recorded in it with the one in use.

        On a resumed fit A has already been loaded in ``setup`` (which runs before the checkpoint
        is restored); a different file than the one the checkpoint was trained with is refused."""
        _strip_a(checkpoint.get("state_dict"))
        _strip_a(checkpoint.get("current_model_state"))
        ref = checkpoint.get(A_REF_KEY) or {}
        ref_sha, cur = ref.get("sha256"), self.hparams.a_sha256
        if ref_sha and cur and ref_sha != cur:
            msg = (
                f"the checkpoint was trained against A with sha256 {ref_sha[:12]}… ({ref.get('path')}) but "
                f"the A in use ({self.hparams.a_checkpoint}) has sha256 {cur[:12]}…"
            )
            fitting = self._trainer is not None and self._trainer.state.fn == "fit"
            if fitting:
                raise ValueError(f"MotionDiffusionModule: {msg}; resume with the original A file")
            warnings.warn(f"MotionDiffusionModule: {msg}", stacklevel=3)
        elif ref_sha and cur is None:
            self.hparams.a_sha256 = ref_sha
        if ref.get("path") and self.hparams.a_checkpoint is None:
            self.hparams.a_checkpoint = ref["path"]
