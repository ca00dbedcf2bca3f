"""The one loader of checkpoints: M (the motion generator), A (the audio generator), T (the transcriber)
and the A that an M was trained with, plus the device every command runs on.

**Loading never runs code.** Every file is read by :mod:`violin_lightning.checkpoint_io` (the leaf below
the models), with ``torch.load(weights_only=True)`` only; this module builds the models from what it reads.

Public API::

    read_checkpoint(path, what="checkpoint") -> dict          # the safe load, or CheckpointError
    read_resume_checkpoint(path, what) -> dict                 # the same; a refusal offers the newest good one
    checkpoint_kind(ckpt: dict) -> "A" | "M" | None
    load_m(path, device="cpu") -> MotionDiffusionModule        # eval mode, no grad, EMA weights
    load_a(path, device="cpu", layout=None) -> AudioGeneratorModule
    load_t(path, device="cpu") -> TranscriberModule              # the transcriber of guided generation
    upgrade_hparams(hp, kind, path) -> dict                     # renamed hyperparameters -> the current names
    data_spec(m, window=None) -> DataSpec                       # fps, window, mel settings of M's data
    find_a(m, a_ckpt=None) -> (AudioGeneratorModule | None, message)
    resolve_device("auto" | "cpu" | "cuda" | ...) -> torch.device
"""

from __future__ import annotations

import inspect
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from violin_lightning.checkpoint_io import (  # noqa: F401 - the public API of checkpoints, read from the leaf
    M_REQUIRED,
    RENAMED_HPARAMS,
    RETIRED_HPARAMS,
    checkpoint_kind,
    file_sha256,
    newest_readable_beside,
    read_checkpoint,
    read_resume_checkpoint,
    refuse_kind,
    state_dict_digest,
    upgrade_hparams,
)
from violin_lightning.errors import CheckpointError


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """``"auto"`` (or None): CUDA when available, else the CPU; otherwise the named device, which must
    exist."""
    if device is None or str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(str(device))
    except RuntimeError as err:
        raise CheckpointError(f"device {device!r} is not a device name (auto, cpu, cuda, cuda:1, ...)") from err
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise CheckpointError(f"device {device!r} was asked for but CUDA is not available")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise CheckpointError(f"device {device!r} was asked for but this machine has "
                              f"{torch.cuda.device_count()} CUDA device(s)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise CheckpointError(f"device {device!r} was asked for but Apple's MPS is not available on this machine")
    if dev.type not in ("cpu", "cuda", "mps"):
        raise CheckpointError(f"device {device!r} is not supported (auto, cpu, cuda, cuda:1, mps)")
    return dev


def load_m(path: os.PathLike | str, device: str | torch.device = "cpu"):
    """M from ``path`` in eval mode with no gradients, on ``device``: the weights in the checkpoint's
    ``state_dict`` (the EMA weights when M was trained with EMA). The module gets ``checkpoint_path``
    and ``data_hparams`` (the data module's settings stored in the checkpoint, or None). Hyperparameters
    this version does not know are ignored with a warning naming them."""
    from violin_lightning.models.motion.module import MotionDiffusionModule

    path = Path(path)
    ckpt = read_checkpoint(path, "M checkpoint")
    refuse_kind(path, checkpoint_kind(ckpt), "M")
    hp = upgrade_hparams(ckpt["hyper_parameters"], "M", path)
    accepted = set(inspect.signature(MotionDiffusionModule.__init__).parameters) - {"self"}
    unknown = sorted(set(hp) - accepted)
    if unknown:
        warnings.warn(f"M checkpoint {path}: ignoring hyperparameters this version does not have: {unknown}",
                      stacklevel=2)
    try:
        m = MotionDiffusionModule(**{k: v for k, v in hp.items() if k in accepted})
        m.on_load_checkpoint(ckpt)
        m.load_state_dict(ckpt["state_dict"], strict=True)
    except (RuntimeError, ValueError, TypeError) as err:
        raise CheckpointError(f"M checkpoint {path} does not match MotionDiffusionModule: {err}") from None
    if not bool(m.motion_normalizer.initialized) or not bool(m.mel_normalizer.initialized):
        raise CheckpointError(f"M checkpoint {path} holds no normalisation statistics (was it saved before fit?)")
    data = ckpt.get("datamodule_hyper_parameters")
    m.checkpoint_path = str(path)
    m.data_hparams = dict(data) if isinstance(data, dict) else None
    m.to(resolve_device(device)).eval()
    for p in m.parameters():
        p.requires_grad_(False)
    return m


def load_a(path: os.PathLike | str, device: str | torch.device = "cpu", layout: dict | None = None):
    """A from ``path``, frozen (eval mode, no gradients), on ``device``; its layout is checked against
    the current skeleton and against ``layout`` when given (:class:`LayoutMismatchError` naming the file)."""
    from violin_lightning.models.audio_generator import AudioGeneratorModule

    return AudioGeneratorModule.load_frozen(path, resolve_device(device), layout=layout)


def load_t(path: os.PathLike | str, device: str | torch.device = "cpu"):
    """T (the transcriber) from ``path`` in eval mode with no gradients, on ``device``."""
    from violin_lightning.models.transcriber import TranscriberModule

    path = Path(path)
    ckpt = read_checkpoint(path, "T checkpoint")
    refuse_kind(path, checkpoint_kind(ckpt), "T")
    hp = upgrade_hparams(ckpt["hyper_parameters"], "T", path)
    try:
        t = TranscriberModule(**hp)
        t.load_state_dict(ckpt["state_dict"], strict=True)
    except (RuntimeError, ValueError, TypeError) as err:
        raise CheckpointError(f"T checkpoint {path} does not match TranscriberModule: {err}") from None
    data = ckpt.get("datamodule_hyper_parameters")
    t.checkpoint_path = str(path)
    t.data_hparams = dict(data) if isinstance(data, dict) else None
    t.to(resolve_device(device)).eval()
    for p in t.parameters():
        p.requires_grad_(False)
    return t


@dataclass
class DataSpec:
    """What running M on new audio needs to know about its training data: frame rate, window, clean
    prefix, mel settings (``features``: sample_rate, n_fft, fmin, fmax) and where they came from."""

    fps: float
    window: int
    n_prev: int
    n_mels: int
    n_performers: int
    pitch_min: int
    pitch_max: int
    features: dict
    source: str

    def mel(self, audio, sr: int, what: str = "audio"):
        """The log-mel ``[F, n_mels]`` of ``audio`` (``[S]`` or ``[S, C]`` at ``sr`` Hz) exactly as M's training
        data computed it; an :class:`InputError` naming ``what`` when it is shorter than M's clean prefix."""
        from violin_lightning.data.features import mel_spectrogram
        from violin_lightning.errors import InputError

        f = self.features
        mel = mel_spectrogram(audio, sr, self.fps, n_mels=self.n_mels, target_sr=f["sample_rate"], n_fft=f["n_fft"],
                              fmin=f["fmin"], fmax=f["fmax"])  # fmt: skip
        need = max(self.n_prev, 4)
        if mel.shape[0] < need:
            raise InputError(f"{what} is {1000 * len(audio) / sr:.1f} ms long, {mel.shape[0]} frames "
                             f"at {self.fps:g} fps; "
                             f"at least {need} frames ({1000 * need / self.fps:.0f} ms) are needed")  # fmt: skip
        return mel


def _stored_data_settings(model, kind: str, window: int | None, hint: str = "") -> tuple[dict, int, str]:
    """The mel settings, window and their source of a loaded M or T (``kind``): the data module's settings
    stored in its checkpoint, or, for a checkpoint without them, the data defaults (with a warning that
    ends with ``hint``); ``window`` overrides the window length (frames). A stored fps or mel count that
    disagrees with the model's is a :class:`CheckpointError`."""
    from violin_lightning.data import cache

    hp = model.hparams
    found = getattr(model, "data_hparams", None)
    where = getattr(model, "checkpoint_path", None) or kind
    source = f"the data settings stored in {where}"
    if not found:
        found, source = {}, "the data defaults"
        warnings.warn(f"{where}: no data settings in the checkpoint; using the data defaults "
                      f"({cache.DEFAULT_FEATURES['sample_rate']} Hz, n_fft auto, fmin 30 Hz, window 480 frames){hint}",
                      stacklevel=3)  # fmt: skip
    for k in ("fps", "n_mels"):
        theirs = found.get(k)
        if theirs is not None and abs(float(theirs) - float(hp[k])) > 1e-6:
            raise CheckpointError(f"{kind} checkpoint {where}: {kind} has {k}={hp[k]} but its data "
                                  f"settings have {theirs}")
    feats = {k: found.get(k, cache.DEFAULT_FEATURES[k]) for k in ("sample_rate", "n_fft", "fmin", "fmax")}
    trained = int(found.get("window") or 480)
    win = int(window) if window else trained
    if win < 1:
        raise CheckpointError(f"window must be >= 1 frame, got {win}")
    if win > trained:
        # attention over a window costs its square, and the model has never seen a longer one
        raise CheckpointError(f"window={win} is longer than the {trained} frames {kind} checkpoint "
                              f"{where} was trained on "
                              f"(from {source}); long audio is read window by window, so leave window unset "
                              f"or at most {trained}")  # fmt: skip
    return feats, win, source


def data_spec(m, window: int | None = None) -> DataSpec:
    """The :class:`DataSpec` of M (loaded by :func:`load_m`): the data module's settings stored in
    its checkpoint, or, for a checkpoint without them, the data defaults (with a warning).
    ``window`` overrides the window length (frames)."""
    hp = m.hparams
    feats, win, source = _stored_data_settings(m, "M", window, ": pass window=... if M was trained on other windows")
    return DataSpec(
        fps=float(hp["fps"]), window=win, n_prev=int(hp["n_prev"]), n_mels=int(hp["n_mels"]),
        n_performers=int(hp["n_performers"]), pitch_min=int(hp["pitch_min"]), pitch_max=int(hp["pitch_max"]),
        features=feats, source=source,
    )  # fmt: skip


def t_data_spec(t, window: int | None = None) -> DataSpec:
    """The :class:`DataSpec` of T (loaded by :func:`load_t`) for reading new audio on its own, without
    an M: T's frame rate, mel bins and pitch range, and the mel settings and window of the data module
    stored in its checkpoint (the data defaults, with a warning, for a checkpoint without them).
    ``window`` overrides the window length (frames). T needs no clean prefix and knows no performers."""
    hp = t.hparams
    feats, win, source = _stored_data_settings(t, "T", window)
    return DataSpec(fps=float(hp["fps"]), window=win, n_prev=0, n_mels=int(hp["n_mels"]), n_performers=0,
                    pitch_min=int(hp["pitch_min"]), pitch_max=int(hp["pitch_max"]), features=feats,
                    source=source)  # fmt: skip


def find_a(m, a_ckpt: os.PathLike | str | None = None):
    """``(A or None, message)`` for M: A from ``a_ckpt`` when given (a sha256 that differs from the one M
    recorded is noted), else the A recorded in M's checkpoint (a relative path is tried from the working
    directory and from the checkpoint's folders), whose sha256 must match. None with the reason when
    there is none; a given ``a_ckpt`` that cannot be used is a :class:`CheckpointError`."""
    from violin_lightning.errors import LayoutMismatchError

    recorded, sha = m.hparams.get("a_checkpoint"), m.hparams.get("a_sha256")
    where = getattr(m, "checkpoint_path", None) or "M"
    if a_ckpt is not None:
        path = Path(a_ckpt)
        note = " (not the A this M was trained with: its sha256 differs)" if sha and file_sha256(path) != sha else ""
        try:
            return load_a(path, next(m.parameters()).device, layout=m.layout()), f"A from {path}{note}"
        except LayoutMismatchError as err:
            raise CheckpointError(str(err)) from None
    if not recorded:
        return None, f"no A checkpoint is recorded in {where} and none was given (a_ckpt=...)"
    stored = Path(recorded)
    cands = [stored] if stored.is_absolute() else [stored, *(p / stored for p in Path(where).resolve().parents)]
    path = next((c for c in cands if c.is_file()), None)
    if path is None:
        return None, f"the A checkpoint recorded in {where} ({stored}) does not exist; pass a_ckpt=..."
    if sha and file_sha256(path) != sha:
        return (None,
                f"the A checkpoint at {path} is not the one recorded in {where} (sha256 differs); pass "
                f"a_ckpt=... to use it anyway")
    try:
        a = load_a(path, next(m.parameters()).device, layout=m.layout())
    except (CheckpointError, LayoutMismatchError) as err:
        return None, f"the A recorded in {where} cannot be used: {err}"
    return a, f"A from {path} (recorded in M's checkpoint)"
