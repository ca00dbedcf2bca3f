"""One scorer for generated motion: every measure of the results table, from one set of metric objects.

M's validation and test steps and every row of ``violin-evaluate`` (the M arms and the baselines)
call :meth:`MotionScorer.update` with predicted windows and the batch they were predicted for, and
read :meth:`MotionScorer.compute`; so the table and M's ``test/*`` logs are the same numbers.

Keys of :meth:`MotionScorer.compute` (the names M logs under ``val/`` and ``test/``):

* ``l1``, ``dtw``, ``jerk`` (metres, m/frame³) and, per reported group, ``l1_<group>`` ... (``groups``);
* ``jerk_ratio`` (and ``jerk_ratio_<group>``): Jerk over the ground truth's Jerk on the same windows;
* ``bone_std_mm`` and ``bone_std_max_mm``: the mean and the maximum over bones of each bone's length
  std within a window (:mod:`violin_lightning.metrics.body`); ``foot_speed_mm_s`` and
  ``foot_speed_p95_mm_s``: the feet's speed in the pelvis frame;
* ``ard`` (by the A given to ``update``) and ``ard_judge`` (by the judge A), when given;
* ``oracle_note_f1``, ``oracle_onset_f1``, ``oracle_string_accuracy``, ``oracle_semitone_error`` and
  ``bowing_f1`` (when ``oracle``);
* ``judge_note_f1``: the judge A's reading of the motion against the true notes (when a judge is given);
* ``guide_note_f1``: the note F1 of the notes the motion was guided by (a transcription's) against the
  true notes (when ``guide_notes`` are given);
* the field's measures (:data:`~violin_lightning.metrics.field_classes.FIELD_KEYS`), when a
  :class:`~violin_lightning.metrics.field_classes.FieldScorer` is attached (:meth:`MotionScorer.attach_field`;
  ``violin-evaluate measures=field`` does).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from violin_lightning.metrics.body import BoneLengthStd, FootSpeed
from violin_lightning.metrics.classes import (
    ARD,
    BowingF1,
    OracleMeasures,
    TranscriptionMeasures,
    group_metrics,
)


def updated(metric) -> bool:
    """Whether ``metric`` was updated on any rank: its ``update_count``, summed over the ranks under
    torch.distributed (every rank must call ``compute`` alike, or the ranks that did wait for the
    others in its sync)."""
    n = int(metric.update_count)
    dist = torch.distributed
    if not (dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
        return n > 0
    t = torch.tensor([n], dtype=torch.long, device=metric.device)
    dist.all_reduce(t)
    return int(t.item()) > 0


class MotionScorer(nn.Module):
    """Every measure of predicted motion ``[B, F, 77, 3]`` (violin-local, metres) against a batch
    (``motion``, ``midi``, ``mask``). ``groups``: the row groups of L1/DTW/Jerk (``("all",)`` for the
    plain measures only). ``oracle``: also the oracle's note measures and bowing F1."""

    def __init__(self, fps: float, pitch_min: int, groups: Sequence[str] = ("all",), oracle: bool = True) -> None:
        super().__init__()
        self.l1 = group_metrics("l1", groups)
        self.dtw = group_metrics("dtw", groups)
        self.jerk = group_metrics("jerk", groups, fps=float(fps))
        self.jerk_gt = group_metrics("jerk", groups, fps=float(fps))
        self.bones = BoneLengthStd()
        self.feet = FootSpeed(fps)
        self.ard = ARD()
        self.ard_judge = ARD()
        self.oracle = OracleMeasures(fps, pitch_min) if oracle else None
        self.bowing = BowingF1(fps) if oracle else None
        self.judge_notes = TranscriptionMeasures(fps, pitch_min)
        self.guide_notes = TranscriptionMeasures(fps, pitch_min)
        self.field = None

    def attach_field(self, field: nn.Module | None) -> None:
        """Score the field's measures with ``field`` (a :class:`~violin_lightning.metrics.field_classes.FieldScorer`)
        too, from the next update on; None detaches it."""
        self.field = field

    @torch.no_grad()
    def update(self, pred: Tensor, batch: dict, a: Any = None, judge: Any = None,
               guide_notes: list | None = None) -> None:
        """Score ``pred`` against ``batch``; ``a``/``judge``: the A's that score ARD (None: not scored);
        ``guide_notes``: the notes the motion was guided by, one array per window."""
        target, midi = batch["motion"].to(pred), batch["midi"]
        mask = batch.get("mask")
        mask = torch.ones(pred.shape[:2], dtype=torch.bool, device=pred.device) if mask is None else mask.bool()
        self.l1.update(pred, target, mask)
        self.dtw.update(pred, target, mask)
        self.jerk.update(pred, mask)
        self.jerk_gt.update(target, mask)
        self.bones.update(pred, mask)
        self.feet.update(pred, mask)
        for metric, model in ((self.ard, a), (self.ard_judge, judge)):
            if model is not None:
                metric.update(pred, midi, mask, a_model=model)
        if self.oracle is not None:
            self.oracle.update(pred, target, midi, mask)
            self.bowing.update(pred, target, mask)
        if judge is not None:
            self.judge_notes.update(judge.midi_from_motion(pred.to(next(judge.parameters()).device),
                                                           mask=mask.to(next(judge.parameters()).device)), midi, mask)
        if guide_notes is not None:
            self.guide_notes.update(list(guide_notes), midi, mask)
        if self.field is not None:
            self.field.update(pred, batch)

    def compute(self) -> dict[str, float]:
        """The measures of every window scored since the last :meth:`reset` (see the module docstring).
        Under DDP a measure is computed when any rank scored a window (:func:`updated`), so that every
        rank takes part in the same syncs, also a rank that sampled none of its batches."""
        out: dict[str, float] = {}
        for coll in (self.l1, self.dtw, self.jerk):
            if updated(coll[next(iter(coll.keys()))]):
                out.update({k: float(v) for k, v in coll.compute().items()})
        if updated(self.jerk_gt["jerk"]):
            out.update({k.replace("jerk", "jerk_ratio", 1): out[k] / float(v) if float(v) > 0 else float("nan")
                        for k, v in self.jerk_gt.compute().items() if k in out})  # fmt: skip
        if updated(self.bones):
            std = self.bones.compute()
            out["bone_std_mm"], out["bone_std_max_mm"] = float(std.mean()), float(std.max())
            feet = self.feet.compute()
            out["foot_speed_mm_s"], out["foot_speed_p95_mm_s"] = float(feet["mean"]), float(feet["p95"])
        for key, metric in (("ard", self.ard), ("ard_judge", self.ard_judge)):
            if updated(metric):
                out[key] = float(metric.compute())
        if self.oracle is not None and updated(self.oracle):
            out.update({f"oracle_{k}": float(v) for k, v in self.oracle.compute().items()})
            out["bowing_f1"] = float(self.bowing.compute())
        for key, metric in (("judge_note_f1", self.judge_notes), ("guide_note_f1", self.guide_notes)):
            if updated(metric):
                out[key] = float(metric.compute()["note_f1"])
        if self.field is not None:
            out.update(self.field.compute())
        return out

    def reset(self) -> None:
        for m in (self.l1, self.dtw, self.jerk, self.jerk_gt, self.bones, self.feet, self.ard, self.ard_judge,
                  self.oracle, self.bowing, self.judge_notes,
                  self.guide_notes, self.field):  # fmt: skip
            if m is not None:
                m.reset()
