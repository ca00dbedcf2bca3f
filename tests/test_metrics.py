"""L1, Jerk and ARD (paper eqs. 9, 11, 12): functional forms and Metric classes against NumPy
references, batch splitting, per-group variants, and that ARD never owns A."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from torch import nn
from torchmetrics.utilities.data import dim_zero_sum

from violin_lightning import skeleton as sk
from violin_lightning.metrics import (
    ARD,
    DTW,
    L1,
    REPORT_GROUPS,
    Jerk,
    ard,
    ard_from_rolls,
    group_metrics,
    jerk,
    l1,
    per_group,
    report_groups,
)
from violin_lightning.metrics import functional as Fm

P = 48


def _motion(seed=0, B=4, F=20, R=sk.N_ROWS):
    g = torch.Generator().manual_seed(seed)
    pred = 0.1 * torch.randn(B, F, R, 3, generator=g, dtype=torch.float64)
    target = 0.1 * torch.randn(B, F, R, 3, generator=g, dtype=torch.float64)
    mask = torch.rand(B, F, generator=g) > 0.25
    mask[1] = False
    mask[0] = True
    return pred, target, mask


# --- NumPy references ------------------------------------------------------------------------


def l1_ref(pred, target, mask, rows=None):
    p, t = np.asarray(pred), np.asarray(target)
    if rows is not None:
        p, t = p[:, :, rows], t[:, :, rows]
    per_frame = []
    for b in range(p.shape[0]):
        for f in range(p.shape[1]):
            if mask is None or mask[b, f]:
                per_frame.append(np.mean(np.abs(p[b, f] - t[b, f])))
    return np.mean(per_frame)


def jerk_ref(x, mask, rows=None):
    x = np.asarray(x)
    if rows is not None:
        x = x[:, :, rows]
    vals = []
    for b in range(x.shape[0]):
        for i in range(x.shape[1] - 3):
            if mask is None or all(mask[b, i : i + 4]):
                d3 = x[b, i + 3] - 3 * x[b, i + 2] + 3 * x[b, i + 1] - x[b, i]
                vals.append(np.mean(np.abs(d3)))
    return np.mean(vals)


def ard_ref(midi_true, midi_pred, mask):
    vals = []
    for b in range(midi_true.shape[0]):
        for f in range(midi_true.shape[1]):
            if mask is None or mask[b, f]:
                vals.append(np.sqrt(np.sum((midi_true[b, f] - midi_pred[b, f]) ** 2)))
    return np.mean(vals)


class ToyA(nn.Module):
    """A fixed linear map from A's input rows to the 3·P MIDI vector, then a sigmoid."""

    pitch_min, pitch_max, fps = 55, 102, 60.0

    def __init__(self, seed=0):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.lin = nn.Linear(len(sk.A_INPUT_ROWS) * 3, 3 * P, dtype=torch.float64)
        with torch.no_grad():
            self.lin.weight.copy_(torch.randn(self.lin.weight.shape, generator=g, dtype=torch.float64))
            self.lin.bias.copy_(torch.randn(self.lin.bias.shape, generator=g, dtype=torch.float64))

    def midi_from_motion(self, x):
        B, F = x.shape[:2]
        z = x[:, :, list(sk.A_INPUT_ROWS)].reshape(B, F, -1)
        return torch.sigmoid(self.lin(z)).reshape(B, F, 3, P)

    def numpy_forward(self, x):
        B, F = x.shape[:2]
        z = x[:, :, list(sk.A_INPUT_ROWS)].reshape(B, F, -1)
        w, b = self.lin.weight.detach().numpy(), self.lin.bias.detach().numpy()
        return (1 / (1 + np.exp(-(z @ w.T + b)))).reshape(B, F, 3, P)


def _true_midi(seed, B, F):
    g = torch.Generator().manual_seed(seed)
    m = torch.zeros(B, F, 3, P, dtype=torch.float64)
    m[:, :, :2] = (torch.rand(B, F, 2, P, generator=g) > 0.9).double()
    m[:, :, 2] = m[:, :, 1] * torch.rand(B, F, P, generator=g, dtype=torch.float64)
    return m


# --- L1 ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("rows", [None, "bow", "left_hand", [0, 5, 76]])
def test_l1_matches_numpy(rows):
    pred, target, mask = _motion()
    r = None if rows is None else (list(sk.GROUPS[rows]) if isinstance(rows, str) else rows)
    ref = l1_ref(pred.numpy(), target.numpy(), mask.numpy(), r)
    np.testing.assert_allclose(float(l1(pred, target, mask, rows=rows)), ref, rtol=1e-5)
    m = L1(rows=rows)
    m.update(pred, target, mask)
    np.testing.assert_allclose(float(m.compute()), ref, rtol=1e-5)


def test_l1_without_mask_and_flat_features():
    pred, target, _ = _motion(seed=1)
    flat_p, flat_t = pred.reshape(4, 20, -1), target.reshape(4, 20, -1)
    ref = np.mean(np.abs(pred.numpy() - target.numpy()))
    np.testing.assert_allclose(float(l1(flat_p, flat_t)), ref, rtol=1e-6)
    np.testing.assert_allclose(float(l1(pred, target)), ref, rtol=1e-6)


def test_l1_is_torchmetrics_mae_and_split_equals_whole():
    from torchmetrics.regression import MeanAbsoluteError

    pred, target, mask = _motion(seed=2)
    whole, parts = L1(), L1()
    assert isinstance(whole, MeanAbsoluteError)
    whole.update(pred, target, mask)
    parts.update(pred[:1], target[:1], mask[:1])
    parts.update(pred[1:], target[1:], mask[1:])
    ref = l1_ref(pred.numpy(), target.numpy(), mask.numpy())
    np.testing.assert_allclose(float(whole.compute()), ref, rtol=1e-5)
    np.testing.assert_allclose(float(parts.compute()), ref, rtol=1e-5)
    assert whole.compute().shape == ()


def test_unbatched_model_tensor_is_refused():
    x = torch.zeros(30, sk.N_ROWS, 3)
    with pytest.raises(ValueError, match="unbatched"):
        l1(x, x)
    with pytest.raises(ValueError, match="rows"):
        l1(torch.zeros(2, 3, 9), torch.zeros(2, 3, 9), rows="bow")
    with pytest.raises(ValueError, match="unknown row group"):
        L1(rows="tail")


# --- Jerk -------------------------------------------------------------------------------------


@pytest.mark.parametrize("rows", [None, "right_arm"])
def test_jerk_matches_numpy(rows):
    pred, _, mask = _motion(seed=3, F=25)
    r = None if rows is None else list(sk.GROUPS[rows])
    ref = jerk_ref(pred.numpy(), mask.numpy(), r)
    np.testing.assert_allclose(float(jerk(pred, mask, rows=rows)), ref, rtol=1e-5)
    np.testing.assert_allclose(
        float(jerk(pred, mask, rows=rows, fps=60, physical=True)), ref * 60.0**3, rtol=1e-5
    )
    whole, parts = Jerk(rows=rows), Jerk(rows=rows)
    whole.update(pred, mask)
    parts.update(pred[:3], mask[:3])
    parts.update(pred[3:], mask[3:])
    np.testing.assert_allclose(float(whole.compute()), ref, rtol=1e-5)
    np.testing.assert_allclose(float(parts.compute()), ref, rtol=1e-5)


def test_jerk_of_cubic_is_constant_and_of_quadratic_zero():
    fps, F = 60.0, 40
    i = torch.arange(F, dtype=torch.float64)
    g = torch.Generator().manual_seed(4)
    a, b, c, d = (torch.randn(sk.N_ROWS, 3, generator=g, dtype=torch.float64) * 1e-4 for _ in range(4))
    cubic = a * i[:, None, None] ** 3 + b * i[:, None, None] ** 2 + c * i[:, None, None] + d
    x = cubic[None]
    # Δ³ of a t³ + … is 6a per frame³ at every frame: the per-frame values are all |6a| averaged.
    expected = float((6 * a).abs().mean())
    d3 = x[:, 3:] - 3 * x[:, 2:-1] + 3 * x[:, 1:-2] - x[:, :-3]
    per_frame = d3.abs().mean((-1, -2))
    torch.testing.assert_close(per_frame, torch.full_like(per_frame, expected), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(float(jerk(x)), expected, rtol=1e-6)
    np.testing.assert_allclose(float(jerk(x, fps=fps, physical=True)), expected * fps**3, rtol=1e-6)
    quad = b * i[:, None, None] ** 2 + c * i[:, None, None] + d
    assert float(jerk(quad[None])) < 1e-12
    # A frame counts only with its three successors valid: masking frame 10 removes frames 7..10.
    mask = torch.ones(1, F, dtype=torch.bool)
    mask[0, 10] = False
    _, n = Fm._jerk_update(x, mask)
    assert n == (F - 3) - 4


# --- ARD --------------------------------------------------------------------------------------


def test_ard_with_toy_a_matches_numpy():
    pred, _, mask = _motion(seed=5, B=3, F=16)
    a = ToyA()
    midi = _true_midi(6, 3, 16)
    ref = ard_ref(midi.numpy(), a.numpy_forward(pred.numpy()), mask.numpy())
    np.testing.assert_allclose(float(ard(pred, midi, a, mask).detach()), ref, rtol=1e-5)
    np.testing.assert_allclose(
        float(ard_from_rolls(midi, a.midi_from_motion(pred), mask).detach()), ref, rtol=1e-5
    )
    m = ARD(a_model=a)
    m.update(pred[:1], midi[:1], mask[:1])
    m.update(pred[1:], midi[1:], mask[1:])
    np.testing.assert_allclose(float(m.compute()), ref, rtol=1e-5)
    # A judge A given at update time replaces the construction-time A.
    judge = ToyA(seed=1)
    mj = ARD(a_model=a)
    mj.update(pred, midi, mask, a_model=judge)
    ref_j = ard_ref(midi.numpy(), judge.numpy_forward(pred.numpy()), mask.numpy())
    np.testing.assert_allclose(float(mj.compute()), ref_j, rtol=1e-5)
    assert abs(ref_j - ref) > 1e-3


def test_ard_never_owns_a():
    a = ToyA()
    m = ARD(a_model=a)
    assert set(m.state_dict().keys()) <= {"sum_ard", "total"}
    assert not any(k.startswith("lin") or "weight" in k for k in m.state_dict(keep_vars=True))
    assert list(m.children()) == [] and all(p is None for p in m.parameters())
    clone = m.clone()
    assert clone.a_model is a  # shared, not copied
    assert copy.deepcopy(m).a_model is a
    no_a = ARD()
    with pytest.raises(ValueError, match="no A"):
        no_a.update(torch.zeros(1, 2, sk.N_ROWS, 3), torch.zeros(1, 2, 3, P))


def test_ard_checks_pitch_range_and_shapes():
    a = ToyA()
    with pytest.raises(ValueError, match="pitch range"):
        ard(torch.zeros(1, 2, sk.N_ROWS, 3, dtype=torch.float64), torch.zeros(1, 2, 3, 40), a)
    with pytest.raises(ValueError, match=r"\[B, F, 3, P\]"):
        ard_from_rolls(torch.zeros(2, 3, P), torch.zeros(2, 3, P))


def test_ard_precomputed_rolls_in_metric():
    midi = _true_midi(7, 2, 10)
    pred_rolls = torch.rand(2, 10, 3, P, dtype=torch.float64, generator=torch.Generator().manual_seed(8))
    m = ARD()
    m.update(None, midi, midi_pred=pred_rolls)
    np.testing.assert_allclose(float(m.compute()), ard_ref(midi.numpy(), pred_rolls.numpy(), None), rtol=1e-5)


# --- classes, groups ----------------------------------------------------------------------------


def test_metric_class_conventions():
    for m in (L1(), DTW(), Jerk(), ARD()):
        assert m.full_state_update is False
        assert m.higher_is_better is False
        assert all(fx is dim_zero_sum for fx in m._reductions.values()), type(m)
    assert L1.is_differentiable and Jerk.is_differentiable and not DTW.is_differentiable


def test_report_groups_and_per_group():
    groups = report_groups()
    assert tuple(groups) == REPORT_GROUPS == ("all", "joints", "right_arm", "left_arm", "left_hand", "bow")
    assert groups["bow"] == sk.BOW_POSE_ROWS and len(groups["all"]) == sk.N_ROWS
    pred, target, mask = _motion(seed=9)
    vals = per_group(l1, pred, target, mask)
    for g, rows in groups.items():
        np.testing.assert_allclose(
            float(vals[g]), l1_ref(pred.numpy(), target.numpy(), mask.numpy(), list(rows)), rtol=1e-5
        )
    coll = group_metrics("jerk", fps=60.0)
    assert set(coll.keys()) == {
        "jerk",
        "jerk_joints",
        "jerk_right_arm",
        "jerk_left_arm",
        "jerk_left_hand",
        "jerk_bow",
    }
    coll.update(pred=pred, mask=mask)
    out = coll.compute()
    np.testing.assert_allclose(
        float(out["jerk_left_hand"]),
        jerk_ref(pred.numpy(), mask.numpy(), list(groups["left_hand"])),
        rtol=1e-5,
    )
    coll_l1 = group_metrics("l1", groups=("all", "bow"))
    coll_l1.update(pred=pred, target=target, mask=mask)
    np.testing.assert_allclose(float(coll_l1.compute()["l1_bow"]), float(vals["bow"]), rtol=1e-6)


# --- results tables ---------------------------------------------------------------------------


def test_write_table_round_trip(tmp_path):
    import csv

    from violin_lightning.metrics import format_table, read_table, write_table
    from violin_lightning.metrics.table import protocol_path

    rows = [
        {
            "method": "Ground truth",
            "l1": None,
            "dtw": float("nan"),
            "jerk": 0.000193,
            "ard": torch.tensor(0.0104),
        },
        {"method": "M", "l1": 0.0238, "dtw": 257.0, "jerk": 0.0269, "ard": np.float64(0.0138)},
        {"method": "M + L_ARD", "l1": 0.0238, "dtw": 258.0, "jerk": 0.0265},
    ]
    protocol = {
        "sampler": "DDIM",
        "steps": 50,
        "seeds": [0, 1],
        "n_windows": 12,
        "ard_model": "judge A (seed 1)",
    }
    md, cv = write_table(rows, tmp_path / "sub" / "table1", ["l1", "dtw", "jerk", "ard"], protocol,
                         title="Table 1", float_format={"dtw": ".0f"}, notes=["DTW is not comparable."])  # fmt: skip
    assert md == tmp_path / "sub" / "table1.md" and cv == tmp_path / "sub" / "table1.csv"
    text = md.read_text()
    lines = text.splitlines()
    assert lines[0] == "## Table 1"
    table = [ln for ln in lines if ln.startswith("|")]
    assert table[0] == "| method | l1 | dtw | jerk | ard |"
    assert table[2] == "| M | 0.0238 | 257 | 0.0269 | 0.0138 |"
    assert table[3] == "| M + L_ARD | 0.0238 | 258 | 0.0265 | – |"
    assert table[4] == "| Ground truth | – | – | 0.000193 | 0.0104 |"  # moved last
    for item in (
        "- sampler: DDIM",
        "- steps: 50",
        "- seeds: 0, 1",
        "- n_windows: 12",
        "- ard_model: judge A (seed 1)",
    ):
        assert item in lines
    assert "- DTW is not comparable." in lines
    assert (
        format_table(
            rows,
            ["l1", "dtw", "jerk", "ard"],
            protocol,
            "Table 1",
            {"dtw": ".0f"},
            ["DTW is not comparable."],
        )
        == text
    )
    with cv.open(newline="") as fh:
        recs = list(csv.reader(fh))
    assert recs[0] == ["method", "l1", "dtw", "jerk", "ard"]
    assert recs[3] == ["Ground truth", "", "", "0.000193", repr(float(torch.tensor(0.0104)))]
    back, proto = read_table(cv)
    assert [r["method"] for r in back] == ["M", "M + L_ARD", "Ground truth"]
    assert back[0]["dtw"] == 257.0 and back[1]["ard"] is None and back[2]["jerk"] == 0.000193
    assert proto == {**protocol, "seeds": [0, 1]} and protocol_path(cv).exists()
    with pytest.raises(ValueError, match="ard_model"):
        write_table(
            rows, tmp_path / "t2", ["l1"], {"sampler": "DDIM", "steps": 50, "seeds": 0, "n_windows": 1}
        )
