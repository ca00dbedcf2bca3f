"""Every measure of the results table as a torchmetrics class: accumulated over batches of windows it
equals its functional form computed on all windows at once (with masks, to 1e-6), the note measures
follow the one window rule (at least 8 valid frames), and the scorer reads the same numbers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from violin_lightning import geometry, instrument
from violin_lightning.data.features import midi_rolls
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.metrics import functional as Fm
from violin_lightning.metrics import notes
from violin_lightning.metrics.classes import (
    ARD,
    DTW,
    L1,
    BowingF1,
    Jerk,
    OracleMeasures,
    TranscriptionMeasures,
)
from violin_lightning.metrics.scorer import MotionScorer

FPS, W = 30, 60


class ToyA(torch.nn.Module):
    """A fixed, differentiable stand-in for A: rolls from the left fingertips' x coordinates."""

    pitch_min, pitch_max = 55, 102

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.linspace(-3, 3, 3 * 48, dtype=torch.float64).view(1, 3, 48))

    def midi_from_motion(self, x, mask=None):
        s = x[:, :, 45:49, 0].mean(-1, keepdim=True)[..., None]  # [B, F, 1, 1]
        return torch.sigmoid(10 * s * self.w.to(x.dtype))


@pytest.fixture(scope="module")
def windows():
    """Windows of a synthetic take (truth) and a noisy copy (prediction), with masks: a partial last
    window, a window with 7 valid frames (does not count) and one with a masked gap inside."""
    take = synthesize_take(generate_melody(3, 14.0), 1, 3, fps=FPS, audio="silent", dtype=np.float64)
    x = geometry.to_model_tensor(take.joints, take.bow, take.violin)
    rolls = midi_rolls(take.midi, len(x), FPS)
    n = len(x) // W
    gt = torch.from_numpy(x[: n * W].reshape(n, W, *x.shape[1:]).copy())
    midi = torch.from_numpy(rolls[: n * W].reshape(n, W, *rolls.shape[1:]).copy()).double()
    mask = torch.ones(n, W, dtype=torch.bool)
    mask[-1, 40:] = False
    mask[-2, 7:] = False  # 7 valid frames: too few for the note measures
    mask[1, 20:26] = False  # a gap
    g = torch.Generator().manual_seed(0)
    pred = gt + 0.002 * torch.randn(gt.shape, generator=g, dtype=torch.float64)
    pred_rolls = (midi + 0.3 * torch.rand(midi.shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    pred_rolls[::2, :, 0] = torch.roll(pred_rolls[::2, :, 0], 1, dims=1)  # some onsets one frame late
    return {"pred": pred, "gt": gt, "midi": midi, "mask": mask, "pred_rolls": pred_rolls}


def _batches(n: int) -> list[slice]:
    cuts = [0, 1, 4, 5, n]
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


def _close(a, b) -> None:
    for k in (a.keys() if isinstance(a, dict) else [None]):
        va, vb = (a[k], b[k]) if k is not None else (a, b)
        assert float(va) == pytest.approx(float(vb), abs=1e-6, rel=1e-6), k


def test_every_measure_over_batches_equals_its_functional_form(windows):
    p, g, midi, mask, pr = (windows[k] for k in ("pred", "gt", "midi", "mask", "pred_rolls"))
    a = ToyA()
    cases = [
        (L1(), lambda s: (p[s], g[s], mask[s]), Fm.l1(p, g, mask)),
        (DTW(), lambda s: (p[s], g[s], mask[s]), Fm.dtw(p, g, mask)),
        (Jerk(fps=FPS), lambda s: (p[s], mask[s]), Fm.jerk(p, mask, fps=FPS)),
        (ARD(a), lambda s: (p[s], midi[s], mask[s]), Fm.ard(p, midi, a, mask)),
        (TranscriptionMeasures(FPS, 55), lambda s: (pr[s], midi[s], mask[s]),
         notes.transcription_measures(pr, midi, mask, fps=FPS, pitch_min=55)),
        (OracleMeasures(FPS, 55), lambda s: (p[s], g[s], midi[s], mask[s]),
         notes.oracle_window_measures(p, g, midi, mask, fps=FPS, pitch_min=55)),
        (BowingF1(FPS), lambda s: (p[s], g[s], mask[s]), notes.bowing_window_f1(p, g, mask, fps=FPS)),
    ]  # fmt: skip
    for metric, args, whole in cases:
        for s in _batches(len(p)):
            metric.update(*args(s))
        _close(metric.compute(), whole)


def test_note_measures_follow_the_window_rule_against_a_hand_loop(windows):
    p, g, midi, mask, pr = (windows[k] for k in ("pred", "gt", "midi", "mask", "pred_rolls"))
    counted = [i for i in range(len(p)) if int(mask[i].sum()) >= notes.MIN_WINDOW_FRAMES]
    assert len(counted) == len(p) - 1  # the 7-frame window is left out
    ref = {"note_f1": [], "onset_f1": [], "string_accuracy": [], "semitone_error": [], "bowing_f1": []}
    trans = {"note_f1": [], "onset_f1": []}
    for i in counted:
        k = mask[i].numpy()
        true_notes = notes.rolls_to_notes(midi[i].numpy()[k], FPS, 55)
        om = notes.oracle_measures(instrument.decode(p[i].numpy()[k], FPS), instrument.decode(g[i].numpy()[k], FPS),
                                   true_notes)  # fmt: skip
        for key in ("note_f1", "onset_f1", "string_accuracy", "semitone_error"):
            ref[key].append(om[key])
        ref["bowing_f1"].append(notes.bowing_f1(p[i].numpy()[k], g[i].numpy()[k], FPS))
        est = notes.rolls_to_notes(pr[i].numpy()[k], FPS, 55)
        trans["note_f1"].append(notes.note_f1(true_notes, est))
        trans["onset_f1"].append(notes.onset_f1(true_notes, est))
    got = notes.oracle_window_measures(p, g, midi, mask, fps=FPS, pitch_min=55)
    for key in ("note_f1", "onset_f1", "string_accuracy", "semitone_error"):
        assert float(got[key]) == pytest.approx(np.nanmean(ref[key]), abs=1e-9), key
    assert float(notes.bowing_window_f1(p, g, mask, fps=FPS)) == pytest.approx(np.mean(ref["bowing_f1"]), abs=1e-9)
    got_t = notes.transcription_measures(pr, midi, mask, fps=FPS, pitch_min=55)
    for key, vals in trans.items():
        assert float(got_t[key]) == pytest.approx(np.mean(vals), abs=1e-9), key
    # The noisy prediction plays most notes but not all: the measures tell them apart.
    assert 0.3 < float(got["note_f1"]) < 1.0 and float(got["string_accuracy"]) > 0.9
    # Changing the 7-frame window changes nothing; changing a counted one does.
    p2 = p.clone()
    p2[-2] = p2[0]
    _close(notes.oracle_window_measures(p2, g, midi, mask, fps=FPS, pitch_min=55), got)
    p2[0] = g[3]
    assert float(notes.oracle_window_measures(p2, g, midi, mask, fps=FPS,
                                              pitch_min=55)["note_f1"]) != float(got["note_f1"])


def test_scorer_reads_the_same_numbers_as_the_classes(windows):
    p, g, midi, mask = (windows[k] for k in ("pred", "gt", "midi", "mask"))
    a = ToyA()
    sc = MotionScorer(FPS, 55, ("all", "left_hand"))
    for s in _batches(len(p)):
        sc.update(p[s], {"motion": g[s], "midi": midi[s], "mask": mask[s]}, a=a, judge=a)
    out = sc.compute()
    assert out["l1"] == pytest.approx(float(Fm.l1(p, g, mask)), rel=1e-6)
    assert out["l1_left_hand"] == pytest.approx(float(Fm.l1(p, g, mask, rows="left_hand")), rel=1e-6)
    assert out["ard"] == pytest.approx(float(Fm.ard(p, midi, a, mask)), rel=1e-6) and out["ard_judge"] == out["ard"]
    om = notes.oracle_window_measures(p, g, midi, mask, fps=FPS, pitch_min=55)
    assert out["oracle_note_f1"] == pytest.approx(float(om["note_f1"]), abs=1e-9)
    sc.reset()
    assert sc.compute() == {}
