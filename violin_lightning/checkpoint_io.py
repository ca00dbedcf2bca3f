"""Checkpoint I/O, a leaf below the models: read a checkpoint safely, tell its kind, upgrade old
hyperparameter names, and hash a file or a checkpoint's weights.

**Loading never runs code.** Every checkpoint is read with ``torch.load(weights_only=True)``, which
unpickles tensors and plain containers only; our checkpoints hold nothing else (hyperparameters and
data-module settings are stored as plain Python types). A file that the safe loader refuses (a
pickle that names any other class or function, as a crafted file whose ``__reduce__`` calls
``os.system`` does) is refused with :class:`CheckpointError`, naming the file and why, before any of
its objects is built. There is no fallback to a full unpickling.

:mod:`violin_lightning.checkpoints` (above the models) builds M, A and T from what this module reads.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import torch

from violin_lightning.errors import CheckpointError

#: Key of A's self-description in its checkpoints.
A_CHECKPOINT_KEY = "audio_generator"
#: Key of T's self-description in its checkpoints.
T_CHECKPOINT_KEY = "transcriber"


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


#: Hyperparameters an M checkpoint must hold.
M_REQUIRED = ("n_prev", "n_mels", "timesteps", "n_performers", "fps")


#: Hyperparameters renamed since earlier versions, per kind of checkpoint: ``{old name: current name}``.
#: ``velocity_weight`` meant MIDI loudness in A and motion velocity in M; ``velocity_stats_batches`` also
#: set the string-feature statistics.
RENAMED_HPARAMS = {
    "A": {"velocity_weight": "midi_velocity_weight", "velocity_stats_batches": "feature_stats_batches"},
    "M": {"velocity_weight": "motion_velocity_weight"},
}


#: Hyperparameters that earlier versions held one per lever and this one holds in one mapping, per kind of
#: checkpoint: ``{mapping's name: {old name: key in the mapping}}`` (applied after :data:`RENAMED_HPARAMS`).
FOLDED_HPARAMS = {
    "M": {"loss_weights": {"motion_velocity_weight": "motion_velocity", "acceleration_weight": "acceleration",
                           "bone_weight": "bone", "foot_weight": "foot", "contact_weight": "contact",
                           "bow_contact_weight": "bow_contact"}},
}  # fmt: skip
#: Options that earlier versions had and this one does not, per kind of checkpoint: ``{name: the value
#: this version always has, from the other hyperparameters}``. A checkpoint that stores that value loads
#: without the option; any other value is refused.
RETIRED_HPARAMS = {
    "A": {"input_mlp": lambda hp: True},  # the input projection is always Linear -> GELU -> Linear
    "M": {"fusion_heads": lambda hp: hp.get("n_heads")},  # the motion-to-mel attention has n_heads heads
}


def read_checkpoint(path: os.PathLike | str, what: str = "checkpoint") -> dict:
    """The checkpoint at ``path`` as a dict, loaded with ``weights_only=True`` only (on the CPU).
    :class:`CheckpointError` names the file when it is missing, not a PyTorch checkpoint, or holds
    objects the safe loader refuses (loading those would run code from the file)."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"{what} {p} does not exist")
    if not p.is_file():
        raise CheckpointError(f"{what} {p} is not a file")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        reason = str(err).strip().splitlines()
        detail = next((line for line in reason if "GLOBAL" in line or "Unsupported" in line),
                      reason[0] if reason else "")
        if "GLOBAL" not in detail and "global" not in detail:  # not a refused object: bytes that are no pickle at all
            raise CheckpointError(f"{what} {p} could not be read as a PyTorch checkpoint "
                                  f"({detail.strip()}: the file is "
                                  "damaged or not a checkpoint)") from None
        raise CheckpointError(
            f"{what} {p} was refused: it holds Python objects that the safe loader does not allow ({detail.strip()}); "
            "loading it would run code from the file"
        ) from None
    except Exception as err:  # truncated, not a zip/pickle, ...
        raise CheckpointError(f"{what} {p} could not be read as a PyTorch checkpoint "
                              f"({type(err).__name__}: {err})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{what} {p} holds a {type(data).__name__}, not a checkpoint")
    return data


def newest_readable_beside(path: os.PathLike | str) -> tuple[Path, int] | None:
    """``(path, global_step)`` of the newest other training checkpoint (``*.ckpt``, by modification time) in
    the folder of ``path`` (a link is followed) that the safe loader reads; None when there is none."""
    p = Path(path).resolve()
    others = [c for c in p.parent.glob("*.ckpt") if c.is_file() and c.resolve() != p]
    for c in sorted(others, key=lambda c: (c.stat().st_mtime_ns, c.name), reverse=True):
        try:
            ckpt = read_checkpoint(c)
        except CheckpointError:
            continue
        if "global_step" in ckpt and "state_dict" in ckpt:
            return c, int(ckpt["global_step"])
    return None


def read_resume_checkpoint(path: os.PathLike | str, what: str = "ckpt_path") -> dict:
    """:func:`read_checkpoint` for a checkpoint a run resumes from. A corrupt, truncated or refused file is a
    :class:`CheckpointError` that names it and offers the newest readable checkpoint beside it."""
    try:
        return read_checkpoint(path, what)
    except CheckpointError as err:
        found = newest_readable_beside(path) if Path(path).is_file() else None
        offer = (f"; the newest readable checkpoint beside it is {found[0]} (step {found[1]}): resume with "
                 f"ckpt_path={found[0]}"
                 if found else "; no other readable checkpoint is beside it")  # fmt: skip
        raise CheckpointError(f"{err}{offer}") from None


def upgrade_hparams(hp: dict, kind: str, path: os.PathLike | str) -> dict:
    """A copy of the hyperparameters ``hp`` of a ``kind`` ("A", "M" or "T") checkpoint at ``path`` with the
    old names of :data:`RENAMED_HPARAMS` replaced by the current ones, in their place, the options of
    :data:`FOLDED_HPARAMS` gathered into their mapping, and the options of :data:`RETIRED_HPARAMS` dropped. A
    :class:`CheckpointError` names the file and the key when the
    checkpoint holds both a renamed key and its new name, or a retired option at another value than the
    one this version always has."""
    renamed = RENAMED_HPARAMS.get(kind, {})
    both = [f"{old} and {new}" for old, new in renamed.items() if old in hp and new in hp]
    if both:
        raise CheckpointError(f"{kind} checkpoint {path} holds the renamed hyperparameter and its new "
                              f"name: {'; '.join(both)}")
    out = {renamed.get(k, k): v for k, v in hp.items()}
    for name, parts in FOLDED_HPARAMS.get(kind, {}).items():
        old = [k for k in parts if k in out]
        if old and name in out:
            raise CheckpointError(f"{kind} checkpoint {path} holds both {name} and the options it "
                                  f"replaced: {', '.join(old)}")
        if old:  # in the place of the first of them
            folded, gathered = {parts[k]: out[k] for k in old}, {}
            for k, v in out.items():
                if k == old[0]:
                    gathered[name] = folded
                elif k not in parts:
                    gathered[k] = v
            out = gathered
    for name, always in RETIRED_HPARAMS.get(kind, {}).items():
        if name in out and out[name] != (want := always(out)):
            raise CheckpointError(
                f"{kind} checkpoint {path} was trained with {name}={out[name]!r}, an option this version no longer "
                f"has (it always uses {name}={want!r}); load it with the version that trained it"
            )
        out.pop(name, None)
    return out


def checkpoint_kind(ckpt: dict) -> str | None:
    """``"A"`` (an AudioGeneratorModule checkpoint), ``"M"`` (a MotionDiffusionModule one), ``"T"`` (a
    TranscriberModule one) or None."""
    if A_CHECKPOINT_KEY in ckpt and "state_dict" in ckpt:
        return "A"
    if T_CHECKPOINT_KEY in ckpt and isinstance(ckpt.get("hyper_parameters"), dict) and "state_dict" in ckpt:
        return "T"
    hp, sd = ckpt.get("hyper_parameters"), ckpt.get("state_dict")
    if (
        isinstance(hp, dict)
        and isinstance(sd, dict)
        and set(M_REQUIRED) <= set(hp)
        and "motion_normalizer.mean" in sd
        and any(k.startswith("net.") for k in sd)
    ):
        return "M"
    return None


def refuse_kind(path: Path, kind: str | None, want: str) -> None:
    """A :class:`CheckpointError` naming ``path`` when its ``kind`` (:func:`checkpoint_kind`) is not ``want``."""
    names = {"A": "an A (AudioGeneratorModule)", "M": "an M (MotionDiffusionModule)", "T": "a T (TranscriberModule)"}
    if kind == want:
        return
    if kind is None:
        raise CheckpointError(f"{path} is not {names[want]} checkpoint: it lacks its hyperparameters or weights")
    hint = {"M": "ckpt=...", "A": "a_ckpt=...", "T": "t_ckpt=..."}[kind]
    raise CheckpointError(f"{path} is {names[kind]} checkpoint, not {names[want]} checkpoint; pass it as {hint}")


def state_dict_digest(path: os.PathLike | str) -> str:
    """SHA-256 of a checkpoint's weights alone: every tensor of its ``state_dict`` (name, dtype, shape and
    bytes, in name order). Unlike the file's hash it leaves out the run's paths, times and optimizer
    state, so two runs that trained the same weights have the same digest."""
    sd = read_checkpoint(path).get("state_dict", {})
    h = hashlib.sha256()
    for k in sorted(sd):
        v = sd[k]
        if isinstance(v, torch.Tensor):
            t = v.detach().cpu().contiguous()
            h.update(f"{k}:{t.dtype}:{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()
