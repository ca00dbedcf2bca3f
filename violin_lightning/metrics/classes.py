"""``torchmetrics.Metric`` classes for L1, DTW, Jerk and ARD (thin wrappers over
:mod:`violin_lightning.metrics.functional`) and for the note measures (note F1, onset F1, the
oracle's measures, bowing F1; over :mod:`violin_lightning.metrics.notes`), with sum/count states
(``dist_reduce_fx="sum"``), so that values accumulate over batches and reduce exactly across
processes.

Use one instance per stage and log the Metric object (``self.log("val/l1", self.val_l1)``).
Update keywords are shared (``pred``, ``target``, ``midi``, ``mask``), so a ``MetricCollection``
called with keywords hands each metric what it takes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric, MetricCollection
from torchmetrics.regression import MeanAbsoluteError

from violin_lightning.metrics import functional as Fm
from violin_lightning.metrics import notes
from violin_lightning.metrics.functional import REPORT_GROUPS, Rows

__all__ = ["L1", "DTW", "Jerk", "ARD", "TranscriptionMeasures", "OracleMeasures", "BowingF1", "group_metrics"]


class L1(MeanAbsoluteError):
    """Paper eq. 9 (metres): mean over valid frames of the per-frame mean absolute distance over
    the coordinates of ``rows`` (a ``skeleton.GROUPS`` name, row indices, or None = all).

    torchmetrics' ``MeanAbsoluteError`` with its states (``sum_abs_error``, ``total``) over the valid
    frame × coordinate elements; equal to the frame mean because every frame has the same
    coordinates. ``update(pred, target, mask=None)`` with ``[B, F, R, 3]`` or ``[B, F, D]``."""

    is_differentiable = True
    higher_is_better = False
    full_state_update = False

    def __init__(self, rows: Rows = None, **kwargs: Any) -> None:
        super().__init__(num_outputs=1, **kwargs)
        self.rows = Fm.resolve_rows(rows)

    def update(self, pred: Tensor, target: Tensor, mask: Tensor | None = None) -> None:  # type: ignore[override]
        s, n = Fm._l1_update(pred, target, mask, self.rows)
        self.sum_abs_error += s
        self.total += n

    def compute(self) -> Tensor:
        return Fm._l1_compute(self.sum_abs_error, self.total)


class DTW(Metric):
    """Paper eq. 10 (metres): mean over sequence pairs of the L1-cost DTW divided by the pair's
    number of valid frames (see :func:`violin_lightning.metrics.functional.dtw_per_sequence`).

    ``update(pred, target, mask=None)``. ``band``: Sakoe-Chiba radius (frames) or None;
    ``backend``: ``"auto"`` (numba on CPU, torch wavefront on GPU), ``"numba"``, ``"torch"``."""

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(
        self, rows: Rows = None, band: int | None = None, backend: str = "auto", **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        self.rows = Fm.resolve_rows(rows)
        self.band = band
        self.backend = backend
        self.add_state("sum_dtw", default=torch.tensor(0.0), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, pred: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        s, n = Fm._dtw_update(pred, target, mask, rows=self.rows, band=self.band, backend=self.backend)
        self.sum_dtw += s.to(self.sum_dtw.device, self.sum_dtw.dtype)
        self.total += n

    def compute(self) -> Tensor:
        return Fm._dtw_compute(self.sum_dtw, self.total)


class Jerk(Metric):
    """Paper eq. 11: mean over frames of the mean absolute third finite difference of ``pred``
    (m/frame³; m/s³ with ``physical=True``, i.e. × ``fps``³). ``update(pred, mask=None)``; a frame
    counts when it and the next three frames are valid."""

    is_differentiable = True
    higher_is_better = False
    full_state_update = False

    def __init__(self, rows: Rows = None, fps: float = 60.0, physical: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.rows = Fm.resolve_rows(rows)
        self.fps = float(fps)
        self.physical = bool(physical)
        self.add_state("sum_jerk", default=torch.tensor(0.0), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0), dist_reduce_fx="sum")

    def update(self, pred: Tensor, mask: Tensor | None = None) -> None:
        s, n = Fm._jerk_update(pred, mask, self.rows, self.fps, self.physical)
        self.sum_jerk += s.to(self.sum_jerk.device, self.sum_jerk.dtype)
        self.total += n

    def compute(self) -> Tensor:
        return Fm._jerk_compute(self.sum_jerk, self.total)


class _Borrowed:
    """A reference to a model the metric uses but does not own: not an ``nn.Module`` attribute (so it
    is neither a submodule nor in ``state_dict``), shared by ``deepcopy``/``clone`` and dropped when
    pickled."""

    __slots__ = ("obj",)

    def __init__(self, obj: Any) -> None:
        self.obj = obj

    def __deepcopy__(self, memo: dict) -> _Borrowed:
        return self

    def __getstate__(self) -> dict:
        return {"obj": None}

    def __setstate__(self, state: dict) -> None:
        self.obj = state["obj"]


class ARD(Metric):
    """Paper eq. 12: mean over valid frames of the unsquared L2 distance between the true MIDI
    vector (onset, frame, velocity/127 × P pitches) and ``A(pred)``.

    ``update(pred, midi, mask=None, a_model=None, midi_pred=None)``: ``pred [B, F, 77, 3]``
    denormalised violin-local motion, ``midi [B, F, 3, P]`` the true rolls. A is the one given to
    ``update`` or else the one given at construction (the training A, or a judge A trained with
    another seed). A is only borrowed: it is never a submodule or a state, its weights never appear
    in this metric's ``state_dict``, and the metric never moves it or changes its train/eval mode.
    ``midi_pred`` skips A and scores precomputed rolls."""

    is_differentiable = True
    higher_is_better = False
    full_state_update = False

    def __init__(self, a_model: Any = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._a = _Borrowed(a_model)
        self.add_state("sum_ard", default=torch.tensor(0.0), dist_reduce_fx="sum")
        self.add_state("total", default=torch.tensor(0), dist_reduce_fx="sum")

    @property
    def a_model(self) -> Any:
        """The A used when ``update`` gets none (None if not set)."""
        return self._a.obj

    def update(
        self,
        pred: Tensor | None,
        midi: Tensor,
        mask: Tensor | None = None,
        a_model: Any = None,
        midi_pred: Tensor | None = None,
    ) -> None:
        if midi_pred is None:
            a = a_model if a_model is not None else self._a.obj
            if a is None:
                raise ValueError("ARD.update: no A given (pass a_model= to update or to ARD(...))")
            if pred is None:
                raise ValueError("ARD.update: pred is None and no midi_pred given")
            Fm._check_a_compat(a, midi)
            midi_pred = Fm.midi_from_motion(a, pred)
        s, n = Fm._ard_update(midi, midi_pred, mask)
        self.sum_ard += s.to(self.sum_ard.device, self.sum_ard.dtype)
        self.total += n

    def compute(self) -> Tensor:
        return Fm._ard_compute(self.sum_ard, self.total)


class _WindowMeasures(Metric):
    """Means over windows of per-window measures (``names``), with one sum and one count state per
    measure (``dist_reduce_fx="sum"``): the windows that count are those with at least
    :data:`~violin_lightning.metrics.notes.MIN_WINDOW_FRAMES` valid frames, and a measure undefined
    for a window skips it. ``compute() -> {name: mean}`` (NaN where no window counted)."""

    names: tuple[str, ...] = ()
    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("sums", default=torch.zeros(len(self.names), dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("counts", default=torch.zeros(len(self.names), dtype=torch.int64), dist_reduce_fx="sum")

    def _add(self, sums: Tensor, counts: Tensor) -> None:
        self.sums += sums.to(self.sums.device, self.sums.dtype)
        self.counts += counts.to(self.counts.device)

    def compute(self) -> dict[str, Tensor]:
        return notes.measures_compute(self.sums, self.counts, self.names)


class TranscriptionMeasures(_WindowMeasures):
    """**note F1** and **onset F1** of predicted rolls (A's reading of motion, or a transcriber's of
    audio) against the true rolls, per window (:func:`~violin_lightning.metrics.notes.transcription_measures`).
    ``update(pred_rolls [B,F,3,P] or a list of notes [N,4] per window, midi [B,F,3,P], mask=None)``."""

    names = notes.TRANSCRIPTION_MEASURES

    def __init__(
        self, fps: float, pitch_min: int, onset_threshold: float = 0.5, frame_threshold: float = 0.5, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        self.kw = dict(fps=float(fps), pitch_min=int(pitch_min), onset_threshold=float(onset_threshold),
                       frame_threshold=float(frame_threshold))  # fmt: skip

    def update(self, pred_rolls: Tensor | list, midi: Tensor, mask: Tensor | None = None) -> None:
        """``pred_rolls [B,F,3,P]``, or notes already read: a list of one ``[N, 4]`` array per window."""
        if isinstance(pred_rolls, list):
            self._add(*notes._note_list_update(pred_rolls, midi, mask, self.kw["fps"], self.kw["pitch_min"]))
        else:
            self._add(*notes._transcription_update(pred_rolls, midi, mask, **self.kw))


class OracleMeasures(_WindowMeasures):
    """The oracle's reading of motion, per window (:func:`~violin_lightning.metrics.notes.oracle_window_measures`):
    note F1 and onset F1 against the true notes, string accuracy and semitone error against its reading
    of the true motion. ``update(pred [B,F,77,3], target [B,F,77,3], midi [B,F,3,P], mask=None)``."""

    names = notes.ORACLE_MEASURES
    higher_is_better = None  # semitone error is lower-is-better

    def __init__(self, fps: float, pitch_min: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.kw = dict(fps=float(fps), pitch_min=int(pitch_min))

    def update(self, pred: Tensor, target: Tensor, midi: Tensor, mask: Tensor | None = None) -> None:
        self._add(*notes._oracle_update(pred, target, midi, mask, **self.kw))


class BowingF1(_WindowMeasures):
    """**bowing F1** per window (:func:`~violin_lightning.metrics.notes.bowing_window_f1`): bow changes of
    ``pred`` against those of ``target``. ``update(pred, target, mask=None)``; ``compute()`` a scalar."""

    names = ("bowing_f1",)

    def __init__(self, fps: float, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fps = float(fps)

    def update(self, pred: Tensor, target: Tensor, mask: Tensor | None = None) -> None:
        self._add(*notes._bowing_update(pred, target, mask, self.fps))

    def compute(self) -> Tensor:  # type: ignore[override]
        return super().compute()["bowing_f1"]


_KINDS = {"l1": L1, "dtw": DTW, "jerk": Jerk}


def group_metrics(kind: str, groups: Sequence[str] = REPORT_GROUPS, **kwargs: Any) -> MetricCollection:
    """A ``MetricCollection`` of one per-group metric per group: keys ``kind`` for ``"all"`` and
    ``f"{kind}_{group}"`` otherwise (e.g. ``l1``, ``l1_right_arm``). ``kind``: l1, dtw or jerk;
    ``kwargs`` go to each metric (e.g. ``fps``, ``band``)."""
    if kind not in _KINDS:
        raise ValueError(f"group_metrics: kind must be one of {sorted(_KINDS)}, got {kind!r}")
    cls = _KINDS[kind]
    return MetricCollection(
        {(kind if g == "all" else f"{kind}_{g}"): cls(rows=g, **kwargs) for g in groups}, compute_groups=False
    )
