"""Metrics: L1, DTW, Jerk and ARD (paper eqs. 9–12) as functional forms and ``torchmetrics.Metric``
classes, the note measures (note F1, onset F1, the oracle's string accuracy and semitone error,
bowing F1), the rolls-to-notes function and the results-table writer.

Reductions (``docs/paper.md``): every ``||·||₁`` is the mean over coordinates (rows × 3 of the model
tensor, violin-local frame, metres); every metric is a mean over valid frames (DTW: over sequence
pairs, each divided by its number of valid frames).
"""

from violin_lightning.metrics.classes import (
    ARD,
    DTW,
    L1,
    BowingF1,
    Jerk,
    OracleMeasures,
    TranscriptionMeasures,
    group_metrics,
)
from violin_lightning.metrics.functional import (
    REPORT_GROUPS,
    ard,
    ard_from_rolls,
    dtw,
    dtw_per_sequence,
    jerk,
    l1,
    per_group,
    report_groups,
)
from violin_lightning.metrics.notes import (
    bow_changes,
    bowing_f1,
    note_f1,
    note_measures,
    onset_f1,
    oracle_measures,
    rolls_to_notes,
)
from violin_lightning.metrics.table import format_table, read_table, write_table

__all__ = [
    "ARD",
    "DTW",
    "L1",
    "Jerk",
    "TranscriptionMeasures",
    "OracleMeasures",
    "BowingF1",
    "group_metrics",
    "REPORT_GROUPS",
    "ard",
    "ard_from_rolls",
    "dtw",
    "dtw_per_sequence",
    "jerk",
    "l1",
    "per_group",
    "report_groups",
    "bow_changes",
    "bowing_f1",
    "note_f1",
    "note_measures",
    "onset_f1",
    "oracle_measures",
    "rolls_to_notes",
    "format_table",
    "read_table",
    "write_table",
]
