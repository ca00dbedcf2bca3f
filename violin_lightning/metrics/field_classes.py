"""``torchmetrics.Metric`` classes of the field's measures (thin wrappers over
:mod:`violin_lightning.metrics.field`) and :class:`FieldScorer`, the set of them that scores one row of the
``measures=field`` table of ``violin-evaluate``.

Measures that are means over windows or frames keep sum and count states (``dist_reduce_fx="sum"``); FID and
Div keep each window's features (``dist_reduce_fx="cat"``), since a covariance does not add across batches.
Updates take model tensors ``pred [B, F, 77, 3]`` (violin-local, metres) and ``mask [B, F]``; a window counts
with its leading run of valid frames (:func:`~violin_lightning.metrics.field.clip_lengths`) when that run is at
least the measure's window, and an input shorter than the window is refused in one line.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torchmetrics import Metric

from violin_lightning import skeleton as sk
from violin_lightning.metrics import field as Ff
from violin_lightning.metrics.classes import L1
from violin_lightning.metrics.scorer import updated

__all__ = ["FID", "Diversity", "BeatAlign", "PFC", "FootSkating", "PCK", "BoneLengthError", "BowAttackF1",
           "SampleDiversity", "FieldScorer", "FEATURES", "reference_features", "FIELD_KEYS"]  # fmt: skip

#: The feature kinds of FID and Div: ``k`` kinetic, ``g`` geometric.
FEATURES = {"k": (Ff.kinetic_features, 2 * Ff.KINETIC_HALF_WINDOW + 1), "g": (Ff.geometric_features, 2)}


def _clips(pred: Tensor, mask: Tensor | None, least: int, name: str):
    """``(i, clip [n, R, 3])`` of each window whose leading valid run has at least ``least`` frames."""
    pred = Ff._check_motion(pred, name)
    Ff.check_frames(name, pred.shape[1], least)
    for i, n in enumerate(Ff.clip_lengths(mask, pred.shape[0], pred.shape[1])):
        if n >= least:
            yield i, pred[i, :n].detach().cpu()


def features_of(kind: str, pred: Tensor, mask: Tensor | None, fps: float) -> Tensor:
    """``[N, D]`` float64: the ``kind`` features (``k`` or ``g``) of each window that counts."""
    fn, least = FEATURES[kind]
    rows = [fn(Ff.window_frame(c), fps) for _, c in _clips(pred, mask, least, f"FID_{kind}")]
    D = Ff.KINETIC_DIM if kind == "k" else Ff.GEOMETRIC_DIM
    return torch.stack(rows) if rows else torch.zeros(0, D, dtype=torch.float64)


def reference_features(windows: Iterable[dict], fps: float) -> dict[str, Tensor]:
    """``{"k": [N, 72], "g": [N, 32]}``: the real set's features, from windows (dicts with ``motion [F, 77, 3]``
    and optionally ``mask [F]``, as a dataset yields them)."""
    out: dict[str, list[Tensor]] = {"k": [], "g": []}
    for w in windows:
        x = torch.as_tensor(w["motion"])[None]
        m = w.get("mask")
        m = None if m is None else torch.as_tensor(m)[None]
        for kind in out:
            out[kind].append(features_of(kind, x, m, fps))
    return {k: torch.cat(v) if v else torch.zeros(0, 72 if k == "k" else 32, dtype=torch.float64)
            for k, v in out.items()}  # fmt: skip


class _FeatureMetric(Metric):
    """Collects the ``kind`` features of the generated windows; ``real [N, D]`` the real set's (a buffer)."""

    full_state_update = False

    def __init__(self, kind: str, fps: float, real: Tensor | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if kind not in FEATURES:
            raise ValueError(f"feature kind must be one of {sorted(FEATURES)}, got {kind!r}")
        self.kind, self.fps = kind, float(fps)
        self.real = None if real is None else torch.as_tensor(real, dtype=torch.float64).cpu()
        self.add_state("features", default=[], dist_reduce_fx="cat")

    def update(self, pred: Tensor, mask: Tensor | None = None) -> None:
        f = features_of(self.kind, pred, mask, self.fps)
        if len(f):
            self.features.append(f.to(self.device))

    def _sets(self) -> tuple[np.ndarray, np.ndarray]:
        if self.real is None:
            raise ValueError(f"{type(self).__name__}_{self.kind}: no real set given (real=...)")
        feats = self.features
        if isinstance(feats, list):
            feats = torch.cat(feats) if feats else torch.zeros(0, self.real.shape[1], dtype=torch.float64)
        return self.real.numpy(), feats.double().cpu().numpy()


class FID(_FeatureMetric):
    """FID_k (``kind="k"``, AIST++'s kinetic features) or FID_g (``"g"``, Bailando's geometric features) of the
    generated windows against ``real``: ``compute() -> {"fid", "low", "high"}``, the value and its bootstrap
    interval (:func:`~violin_lightning.metrics.field.fid_bootstrap`)."""

    higher_is_better = False

    def __init__(self, kind: str, fps: float, real: Tensor | None = None, n_boot: int = 200, seed: int = 0,
                 **kwargs: Any) -> None:  # fmt: skip
        super().__init__(kind, fps, real, **kwargs)
        self.n_boot, self.seed = int(n_boot), int(seed)

    def compute(self) -> dict[str, Tensor]:
        v, lo, hi = Ff.fid_bootstrap(*self._sets(), n_boot=self.n_boot, seed=self.seed)
        return {k: torch.tensor(x, dtype=torch.float64) for k, x in (("fid", v), ("low", lo), ("high", hi))}


class Diversity(_FeatureMetric):
    """Div_k or Div_g (Bailando): the mean pairwise distance of the generated windows' features, standardised
    by ``real`` (:func:`~violin_lightning.metrics.field.diversity`)."""

    higher_is_better = None

    def compute(self) -> Tensor:
        real, gen = self._sets()
        return torch.tensor(Ff.diversity(real, gen), dtype=torch.float64)


class _MeanOverClips(Metric):
    """The mean over counted windows of a per-clip value (sum and count states)."""

    full_state_update = False
    least = 2
    name = ""

    def __init__(self, fps: float, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fps = float(fps)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0), dist_reduce_fx="sum")

    def _add(self, values: list[float]) -> None:
        values = [v for v in values if not np.isnan(v)]
        self.total += float(sum(values))
        self.count += len(values)

    def compute(self) -> Tensor:
        return self.total / self.count if int(self.count) else torch.tensor(float("nan"), dtype=torch.float64)


class BeatAlign(_MeanOverClips):
    """Beat Align Score, ``variant`` ``"bailando"`` (averaged over the music beats) or ``"fact"`` (over the motion
    beats), the mean over windows with music beats. ``update(pred, mel, mask=None)``: the music beats come from
    librosa's beat tracker on the window's log-mel ``[B, F, n_mels]``."""

    higher_is_better = True

    def __init__(self, variant: str, fps: float, **kwargs: Any) -> None:
        super().__init__(fps, **kwargs)
        if variant not in ("bailando", "fact"):
            raise ValueError(f"BeatAlign: variant must be 'bailando' or 'fact', got {variant!r}")
        self.variant = variant
        self.least = 2 * Ff._frames(Ff.FACT_ORDER_S, fps) + 1

    def update(self, pred: Tensor, mel: Tensor, mask: Tensor | None = None) -> None:
        mel = torch.as_tensor(mel).detach().cpu()
        vals = []
        for i, c in _clips(pred, mask, self.least, f"beat align ({self.variant})"):
            music = Ff.music_beats(mel[i, : c.shape[0]].double().numpy(), self.fps)
            motion = Ff.motion_beats(Ff.window_frame(c), self.fps, self.variant)
            vals.append(Ff.beat_align(music, motion, self.fps, self.variant))
        self._add(vals)


class PFC(_MeanOverClips):
    """Physical Foot Contact (EDGE's formula, fixed; :func:`~violin_lightning.metrics.field.pfc`), m²/s², the
    mean over windows. ``update(pred, mask=None)``."""

    higher_is_better = False
    least = 3

    def update(self, pred: Tensor, mask: Tensor | None = None) -> None:
        self._add([Ff.pfc(Ff.window_frame(c), self.fps) for _, c in _clips(pred, mask, self.least, "PFC")])


class FootSkating(_MeanOverClips):
    """GMD's foot-skating ratio (:func:`~violin_lightning.metrics.field.foot_skating`), the mean over windows.
    ``update(pred, mask=None)``."""

    higher_is_better = False

    def __init__(self, fps: float, **kwargs: Any) -> None:
        super().__init__(fps, **kwargs)
        self.least = (Ff._frames(Ff.SKATE_WINDOW_S, fps) | 1) + 1

    def update(self, pred: Tensor, mask: Tensor | None = None) -> None:
        clips = _clips(pred, mask, self.least, "foot skating")
        self._add([Ff.foot_skating(Ff.window_frame(c), self.fps) for _, c in clips])


class _PerFrame(Metric):
    """The mean over valid frames of a per-frame value of ``pred`` against ``target``."""

    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0), dist_reduce_fx="sum")

    def _per_frame(self, p: Tensor, t: Tensor) -> Tensor:
        raise NotImplementedError

    def update(self, pred: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        pred, target = Ff._check_motion(pred, "pred"), Ff._check_motion(target, "target")
        if pred.shape != target.shape:
            raise ValueError(f"pred and target shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
        B, F = pred.shape[:2]
        m = torch.ones(B, F, dtype=torch.bool) if mask is None else torch.as_tensor(mask).bool().cpu()
        for b in range(B):
            v = self._per_frame(pred[b].detach().cpu(), target[b].detach().cpu())[m[b]]
            self.total += float(v.sum())
            self.count += int(v.numel())

    def compute(self) -> Tensor:
        return self.total / self.count if int(self.count) else torch.tensor(float("nan"), dtype=torch.float64)


class PCK(_PerFrame):
    """PCK at ``alpha`` (default 0.1) normalised by the ground truth's bounding box
    (:func:`~violin_lightning.metrics.field.pck`), the mean over valid frames. ``update(pred, target, mask)``."""

    higher_is_better = True

    def __init__(self, alpha: float = 0.1, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.alpha = float(alpha)

    def _per_frame(self, p: Tensor, t: Tensor) -> Tensor:
        return Ff.pck(p, t, self.alpha)


class BoneLengthError(_PerFrame):
    """The mean over valid frames and bones of ``|L_pred − L_target|`` (mm;
    :func:`~violin_lightning.metrics.field.bone_length_error`). ``update(pred, target, mask)``."""

    higher_is_better = False

    def _per_frame(self, p: Tensor, t: Tensor) -> Tensor:
        return Ff.bone_length_error(p, t)


class BowAttackF1(Metric):
    """**bow-attack F1** (SyncViolinist's definition; not the oracle's "bowing F1" of Table 1): per axis, the sign
    changes of the right wrist's velocity relative to the pelvis (:func:`~violin_lightning.metrics.field.bow_attacks`)
    of ``pred`` matched to those of ``target`` within ±:data:`~violin_lightning.metrics.field.ATTACK_TOLERANCE_S`;
    TP, FP and FN summed over axes and windows, ``F1 = 2TP / (2TP + FP + FN)``. ``update(pred, target, mask)``."""

    higher_is_better = True
    full_state_update = False

    def __init__(self, fps: float, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fps = float(fps)
        self.tol = Ff._frames(Ff.ATTACK_TOLERANCE_S, fps, least=0)
        self.add_state("counts", default=torch.zeros(3, dtype=torch.int64), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        target = Ff._check_motion(target, "target")
        clips = dict(_clips(target, mask, 3, "bow-attack F1"))
        for i, c in _clips(pred, mask, 3, "bow-attack F1"):
            for p_ev, t_ev in zip(Ff.bow_attacks(c), Ff.bow_attacks(clips[i]), strict=True):
                self.counts += torch.tensor(Ff.match_events(p_ev, t_ev, self.tol), device=self.counts.device)

    def compute(self) -> Tensor:
        tp, fp, fn = (int(v) for v in self.counts)
        return torch.tensor(2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else float("nan"), dtype=torch.float64)


class SampleDiversity(Metric):
    """Sample diversity over sampling seeds: ``update(pred, index, mask=None)`` once per seed run, ``index [B]``
    the windows' indices; each window's clip is kept (CPU, float32) and its distance to the clips of the same
    window kept before (:func:`~violin_lightning.metrics.field.sample_diversity` of the pair) is added. ``compute``:
    the mean over those pairs (NaN before a window is seen twice). :meth:`reset` (torchmetrics') keeps the
    clips and sums, so that the pairs span seed runs; :meth:`forget` clears everything."""

    higher_is_better = None
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0), dist_reduce_fx="sum")
        self._seen: dict[int, list[Tensor]] = {}

    def update(self, pred: Tensor, index: Tensor, mask: Tensor | None = None) -> None:
        for i, c in _clips(pred, mask, 1, "sample diversity"):
            key = int(index[i])
            clip = c[:, : sk.J].float()
            for other in self._seen.get(key, []):
                self.total += Ff.sample_diversity([clip, other])
                self.count += 1
            self._seen.setdefault(key, []).append(clip)

    def compute(self) -> Tensor:
        return self.total / self.count if int(self.count) else torch.tensor(float("nan"), dtype=torch.float64)

    def reset(self) -> None:  # the pairs span seed runs: see forget
        pass

    def forget(self) -> None:
        self._seen = {}
        super().reset()


#: The keys of :meth:`FieldScorer.compute`.
FIELD_KEYS: tuple[str, ...] = (
    "fid_k", "fid_k_low", "fid_k_high", "fid_g", "fid_g_low", "fid_g_high", "div_k", "div_g", "bas_bailando",
    "bas_fact", "pfc", "foot_skating", *(f"l1_part_{p}" for p in Ff.PARTS), "pck", "bone_error_mm", "bow_attack_f1",
)  # fmt: skip


class FieldScorer(nn.Module):
    """Every field measure of a table row (:data:`FIELD_KEYS`, and ``sample_diversity`` through
    :meth:`sample_diversity`). ``real``: the real set's features, ``{"k": [N, 72], "g": [N, 32]}``
    (:func:`reference_features` of training windows). ``update(pred, batch)`` reads ``motion``, ``mel``, ``mask``
    and ``index`` of the batch."""

    def __init__(self, fps: float, real: dict[str, Tensor], n_boot: int = 200, seed: int = 0) -> None:
        super().__init__()
        self.fid = nn.ModuleDict({k: FID(k, fps, real[k], n_boot=n_boot, seed=seed) for k in FEATURES})
        self.div = nn.ModuleDict({k: Diversity(k, fps, real[k]) for k in FEATURES})
        self.bas = nn.ModuleDict({v: BeatAlign(v, fps) for v in ("bailando", "fact")})
        self.pfc = PFC(fps)
        self.skating = FootSkating(fps)
        self.l1 = nn.ModuleDict({p: L1(rows=rows) for p, rows in Ff.PARTS.items()})
        self.pck = PCK(0.1)
        self.bones = BoneLengthError()
        self.attacks = BowAttackF1(fps)
        self.samples = SampleDiversity()

    def _per_run(self) -> list[Metric]:
        return [*self.fid.values(), *self.div.values(), *self.bas.values(), self.pfc, self.skating,
                *self.l1.values(), self.pck, self.bones, self.attacks]  # fmt: skip

    @torch.no_grad()
    def update(self, pred: Tensor, batch: dict) -> None:
        target = batch["motion"].to(pred)
        mask = batch.get("mask")
        mask = torch.ones(pred.shape[:2], dtype=torch.bool, device=pred.device) if mask is None else mask.bool()
        for m in (*self.fid.values(), *self.div.values(), self.pfc, self.skating):
            m.update(pred, mask)
        for m in self.bas.values():
            m.update(pred, batch["mel"], mask)
        for m in (*self.l1.values(), self.pck, self.bones, self.attacks):
            m.update(pred, target, mask.to(pred.device))
        if "index" in batch:
            self.samples.update(pred, batch["index"], mask)

    def compute(self) -> dict[str, float]:
        if not updated(self.pfc):
            return {}
        out: dict[str, float] = {}
        for k, m in self.fid.items():
            r = m.compute()
            out[f"fid_{k}"], out[f"fid_{k}_low"], out[f"fid_{k}_high"] = (float(r[x]) for x in ("fid", "low", "high"))
        out |= {f"div_{k}": float(m.compute()) for k, m in self.div.items()}
        out |= {f"bas_{v}": float(m.compute()) for v, m in self.bas.items()}
        out |= {"pfc": float(self.pfc.compute()), "foot_skating": float(self.skating.compute())}
        out |= {f"l1_part_{p}": float(m.compute()) for p, m in self.l1.items()}
        out |= {"pck": float(self.pck.compute()), "bone_error_mm": float(self.bones.compute()),
                "bow_attack_f1": float(self.attacks.compute())}  # fmt: skip
        return out

    def sample_diversity(self) -> float:
        """The sample diversity over every seed run since :meth:`forget` (NaN with one run)."""
        return float(self.samples.compute()) if updated(self.samples) else float("nan")

    def reset(self) -> None:
        """Reset the per-run measures (sample diversity keeps its clips across runs)."""
        for m in self._per_run():
            m.reset()

    def forget(self) -> None:
        self.reset()
        self.samples.forget()
