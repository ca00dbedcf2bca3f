"""The baselines of the results table, scored by the same code as M: each is a LightningModule whose
``test_step`` predicts motion for a batch of test windows and updates a
:class:`~violin_lightning.metrics.scorer.MotionScorer`, exactly as M's ``test_step`` does, so
``trainer.test`` logs the same ``test/*`` names for both.

* ``"mean"``: the training mean pose, in every frame.
* ``"other_take"``: the ground truth of a window from another take (the next window in the split whose
  take differs): real motion that plays other notes.
* ``"ground_truth"``: the window's own ground truth (the measures' ceiling).

With a :class:`~violin_lightning.models.guidance.Guidance` in ``"snap"`` mode the prediction is snapped
onto the guide: the mean pose snapped is the control that shows what the snap alone buys.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch import Tensor

from violin_lightning.metrics.functional import REPORT_GROUPS
from violin_lightning.metrics.scorer import MotionScorer

KINDS = ("mean", "other_take", "ground_truth")


def other_take_index(takes: list[int]) -> list[int]:
    """For each window (by position), the next window (cyclically) from a different take; the next
    window when every window is from one take."""
    n = len(takes)
    return [next((k % n for k in range(i + 1, i + n) if takes[k % n] != takes[i]), (i + 1) % n) for i in range(n)]


class PoseBaseline(L.LightningModule):
    """A baseline predictor (``kind`` in :data:`KINDS`) scored like M. ``mean_pose [77, 3]``: the
    training mean (``"mean"``); ``dataset``: the test windows, of which the first ``n_windows`` (None: all)
    are scored (``"other_take"`` reads the other take's window among them). ``a``/``judge``: the A's that score ARD
    (borrowed, never states)."""

    def __init__(self, kind: str, fps: float, pitch_min: int, mean_pose: Any = None, dataset: Any = None,
                 n_windows: int | None = None, a: Any = None, judge: Any = None,
                 guidance: Any = None) -> None:  # fmt: skip
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        self.kind = kind
        self.scorer = MotionScorer(fps, pitch_min, REPORT_GROUPS)
        self.register_buffer("mean_pose",
                             torch.as_tensor(mean_pose, dtype=torch.float32) if mean_pose is not None else None)
        self.dataset = dataset
        if kind == "other_take":
            takes = [dataset.locate(i)[0] for i in range(n_windows or len(dataset))]
            self.other = other_take_index(takes)
        object.__setattr__(self, "_models", (a, judge))
        self.guidance = guidance  # a Guidance in "snap" mode: the prediction snapped onto its guide

    def predict_windows(self, batch: dict) -> Tensor:
        motion = batch["motion"]
        if self.kind == "ground_truth":
            return motion
        if self.kind == "mean":
            return self.mean_pose.to(motion).expand_as(motion).clone()
        idx = [self.other[int(i)] for i in batch["index"]]
        return torch.stack([self.dataset[j]["motion"] for j in idx]).to(motion)

    def test_step(self, batch: dict, batch_idx: int) -> None:
        a, judge = self._models
        pred, notes = self.predict_windows(batch), None
        if self.guidance is not None:
            guides, notes = self.guidance.batch_guides(batch)
            pred = self.guidance.snap(pred, guides)
        self.scorer.update(pred, batch, a=a, judge=judge,
                           guide_notes=notes if notes is not None and self.guidance.source != "midi" else None)

    def on_test_epoch_end(self) -> None:
        for k, v in self.scorer.compute().items():
            self.log(f"test/{k}", v)
        self.scorer.reset()
