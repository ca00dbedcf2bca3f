"""The field's measures (violin_lightning/metrics/field.py, field_classes.py; docs/measures.md), each against a
reference computed here independently: plain NumPy loops over frames, joints and pairs, or hand-computed cases.
Tolerances follow float64 (the measures compute in float64)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy import linalg

from violin_lightning import skeleton as sk
from violin_lightning.metrics import field as Ff
from violin_lightning.metrics import field_classes as Fc

TOL = 1e-9
FPS = 30.0


def clip(F: int = 40, seed: int = 0, scale: float = 0.05) -> torch.Tensor:
    """A plausible model tensor [F, 77, 3]: a standing skeleton (hips apart, spine up) plus smooth noise."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(sk.N_ROWS, 3, generator=g, dtype=torch.float64) * 0.3
    J = sk.JOINT_INDEX
    base[J["pelvis"]] = torch.tensor([0.0, 0.0, 1.0])
    base[J["l_hip"]], base[J["r_hip"]] = torch.tensor([-0.1, 0.0, 0.95]), torch.tensor([0.1, 0.0, 0.95])
    base[J["spine1"]] = torch.tensor([0.0, 0.02, 1.15])
    t = torch.linspace(0, 1, F, dtype=torch.float64)[:, None, None]
    phase = torch.rand(1, sk.N_ROWS, 3, generator=g, dtype=torch.float64) * 6.28
    return base + scale * torch.sin(6.0 * t + phase) + 0.002 * torch.randn(F, sk.N_ROWS, 3, generator=g,
                                                                          dtype=torch.float64)


# --- references ------------------------------------------------------------------------------------


def ref_kinetic(p: np.ndarray, fps: float, w: int = 2) -> np.ndarray:
    dt, n = 1.0 / fps, len(p)
    out = []
    for j in range(p.shape[1]):
        kh = kv = ee = 0.0
        for i in range(1, n):
            v, c = np.zeros(3), 0
            for k in range(-w, w + 1):
                if i + k - 1 < 0 or i + k >= n:
                    continue
                v += p[i + k, j] - p[i + k - 1, j]
                c += 1
            v /= c * dt
            kh += v[0] ** 2 + v[2] ** 2
            kv += v[1] ** 2
            a, c = np.zeros(3), 0
            for k in range(-w, w + 1):
                if i + k - 1 < 0 or i + k + 1 >= n:
                    continue
                a += ((p[i + k + 1, j] - p[i + k, j]) / dt - (p[i + k, j] - p[i + k - 1, j]) / dt) / dt
                c += 1
            ee += np.linalg.norm(a / c)
        out += [kh / (n - 1), kv / (n - 1), ee / (n - 1)]
    return np.array(out)


def test_kinetic_features_match_a_loop():
    pos = Ff.window_frame(clip())
    np.testing.assert_allclose(Ff.kinetic_features(pos, FPS).numpy(), ref_kinetic(pos.numpy(), FPS), rtol=1e-9,
                               atol=1e-12)


def test_window_frame_is_smpl_like_left_up_forward():
    x = clip()
    pos = Ff.window_frame(x).numpy()
    S = {n: i for i, n in enumerate(Ff.SMPL_NAMES)}
    np.testing.assert_allclose(pos[0, S["root"]], 0.0, atol=TOL)
    assert pos[0, S["lhip"], 0] > 0 > pos[0, S["rhip"], 0]  # x: the performer's left
    assert pos[0, S["belly"], 1] > 0  # y: up the spine
    # a rigid motion of the input leaves the window frame's coordinates unchanged
    R = torch.as_tensor(linalg.expm(np.array([[0, -0.3, 0.2], [0.3, 0, -0.1], [-0.2, 0.1, 0]])))
    moved = x @ R.T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    np.testing.assert_allclose(Ff.window_frame(moved).numpy(), pos, atol=1e-9)


def ref_geometric(p: np.ndarray, fps: float) -> np.ndarray:
    S = {n: i for i, n in enumerate(Ff.SMPL_NAMES)}
    hl, sw, hw, dt = Ff.HUMERUS, Ff.SHOULDER_WIDTH, Ff.HIP_WIDTH, 1.0 / fps
    feats = []
    for t in range(1, len(p)):
        cur, prev = p[t], p[t - 1]

        def P(j, cur=cur):
            special = {"zero": [0, 0, 0], "y_unit": [0, 1, 0], "minus_y_unit": [0, -1, 0],
                       "y_min": [0, cur[:, 1].min(), 0]}  # fmt: skip
            return np.array(special[j], float) if j in special else cur[S[j]]

        def Q(j, prev=prev):
            return prev[S[j]]

        def move(a, b, c, d, th):
            v = (P(d) - P(c)) - (Q(d) - Q(c))
            u = P(b) - P(a)
            return v @ u / np.linalg.norm(u) / dt > th

        def nmove(a, b, c, d, th):
            v = (P(d) - P(a)) - (Q(d) - Q(a))
            u = np.cross(P(c) - P(a), P(b) - P(a))
            return v @ u / np.linalg.norm(u) / dt > th

        def plane(a, b, c, q, th):
            u = np.cross(P(c) - P(a), P(b) - P(a))
            return u @ (P(q) - P(a)) / np.linalg.norm(u) > th

        def nplane(a, b, c, q, th):
            u = P(b) - P(a)
            return u @ (P(q) - P(c)) / np.linalg.norm(u) > th

        def angle(a, b, c, d, rng):
            u, v = P(b) - P(a), P(d) - P(c)
            deg = np.degrees(np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1)))
            return rng[0] < deg < rng[1]

        def fast(a, th):
            return np.linalg.norm(P(a) - Q(a)) / dt > th

        feats.append([
            nmove("neck", "rhip", "lhip", "rwrist", 1.8 * hl), nmove("neck", "lhip", "rhip", "lwrist", 1.8 * hl),
            nplane("chest", "neck", "neck", "rwrist", 0.2 * hl), nplane("chest", "neck", "neck", "lwrist", 0.2 * hl),
            move("belly", "chest", "chest", "rwrist", 1.8 * hl), move("belly", "chest", "chest", "lwrist", 1.8 * hl),
            angle("relbow", "rshoulder", "relbow", "rwrist", (0, 110)),
            angle("lelbow", "lshoulder", "lelbow", "lwrist", (0, 110)),
            nplane("lshoulder", "rshoulder", "lwrist", "rwrist", 2.5 * sw),
            move("lwrist", "rwrist", "rwrist", "lwrist", 1.4 * hl),
            move("rwrist", "root", "lwrist", "root", 1.4 * hl), move("lwrist", "root", "rwrist", "root", 1.4 * hl),
            fast("rwrist", 2.5 * hl), fast("lwrist", 2.5 * hl),
            plane("root", "lhip", "ltoes", "rankle", 0.38 * hl), plane("root", "rhip", "rtoes", "lankle", 0.38 * hl),
            nplane("zero", "y_unit", "y_min", "rankle", 1.2 * hl),
            nplane("zero", "y_unit", "y_min", "lankle", 1.2 * hl),
            nplane("lhip", "rhip", "lankle", "rankle", 2.1 * hw),
            angle("rknee", "rhip", "rknee", "rankle", (0, 110)), angle("lknee", "lhip", "lknee", "lankle", (0, 110)),
            fast("rankle", 2.5 * hl), fast("lankle", 2.5 * hl),
            angle("neck", "root", "rshoulder", "relbow", (25, 180)),
            angle("neck", "root", "lshoulder", "lelbow", (25, 180)),
            angle("neck", "root", "rhip", "rknee", (50, 180)), angle("neck", "root", "lhip", "lknee", (50, 180)),
            plane("rankle", "neck", "lankle", "root", 0.5 * hl), angle("neck", "root", "zero", "y_unit", (70, 110)),
            nplane("zero", "minus_y_unit", "y_min", "rwrist", -1.2 * hl),
            nplane("zero", "minus_y_unit", "y_min", "lwrist", -1.2 * hl), fast("root", 2.3 * hl),
        ])  # fmt: skip
    return np.mean(np.array(feats, float), axis=0)


@pytest.mark.parametrize("scale", [0.05, 0.4])
def test_geometric_features_match_a_loop(scale):
    pos = Ff.window_frame(clip(F=30, seed=3, scale=scale))
    got = Ff.geometric_features(pos, FPS).numpy()
    assert got.shape == (Ff.GEOMETRIC_DIM,)
    np.testing.assert_allclose(got, ref_geometric(pos.numpy(), FPS), atol=TOL)
    assert 0 < got.sum() < Ff.GEOMETRIC_DIM  # some features fire, not all


# --- FID and diversity -----------------------------------------------------------------------------


def ref_fid(real: np.ndarray, gen: np.ndarray) -> float:
    mu, sd = real.mean(0), real.std(0)
    r, g = (real - mu) / sd, (gen - mu) / sd
    s1, s2 = np.cov(g, rowvar=False), np.cov(r, rowvar=False)
    covmean = linalg.sqrtm(s1 @ s2).real
    d = g.mean(0) - r.mean(0)
    return float(d @ d + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


def test_fid_matches_the_sqrtm_formula():
    rng = np.random.default_rng(0)
    real = rng.normal(size=(200, 6)) @ rng.normal(size=(6, 6))
    gen = rng.normal(size=(150, 6)) @ rng.normal(size=(6, 6)) + 0.3
    np.testing.assert_allclose(Ff.fid(real, gen), ref_fid(real, gen), rtol=1e-7)
    assert Ff.fid(real, real) == pytest.approx(0.0, abs=1e-8)


def test_frechet_distance_is_real_and_finite_for_singular_covariances():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(5, 10))  # 5 windows in 10 dimensions: rank-4 covariances
    b = rng.normal(size=(5, 10)) + 1.0
    d = Ff.frechet_distance(a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False))
    assert np.isfinite(d) and d > 0
    # identical singular Gaussians: distance 0 to round-off
    s = np.cov(a, rowvar=False)
    assert Ff.frechet_distance(a.mean(0), s, a.mean(0), s) == pytest.approx(0.0, abs=1e-8)


def test_standardise_drops_the_dimensions_the_real_set_never_changes():
    real = np.c_[np.arange(10.0), np.zeros(10)]
    gen = np.c_[np.arange(10.0) + 1, np.ones(10)]
    r, g = Ff.standardise(real, gen)
    assert r.shape == g.shape == (10, 1)


def test_fid_bootstrap_brackets_the_value():
    rng = np.random.default_rng(2)
    real, gen = rng.normal(size=(80, 4)), rng.normal(size=(40, 4)) + 0.5
    v, lo, hi = Ff.fid_bootstrap(real, gen, n_boot=100, seed=0)
    assert v == pytest.approx(Ff.fid(real, gen))
    assert lo < hi and lo <= v * 1.5 and hi >= v * 0.5


def test_diversity_is_the_mean_pairwise_distance():
    rng = np.random.default_rng(3)
    real, gen = rng.normal(size=(30, 3)) * [1, 2, 3], rng.normal(size=(7, 3))
    g = (gen - real.mean(0)) / real.std(0)
    ref = np.mean([np.linalg.norm(g[i] - g[j]) for i, j in itertools.combinations(range(7), 2)])
    assert Ff.diversity(real, gen) == pytest.approx(ref, rel=1e-12)


# --- Beat Align ------------------------------------------------------------------------------------


def test_beat_align_variants_by_hand():
    fps, sigma = 60.0, Ff.BEAT_SIGMA_S * 60.0  # 3 frames
    music, motion = np.array([10, 40]), np.array([13, 40, 70])
    g = lambda d: np.exp(-(d**2) / (2 * sigma**2))  # noqa: E731
    assert Ff.beat_align(music, motion, fps, "bailando") == pytest.approx((g(3) + g(0)) / 2)
    assert Ff.beat_align(music, motion, fps, "fact") == pytest.approx((g(3) + g(0) + g(30)) / 3)
    assert Ff.beat_align(music, np.array([], int), fps, "fact") == 0.0
    assert np.isnan(Ff.beat_align(np.array([], int), motion, fps, "bailando"))


def test_motion_beats_are_the_speed_minima():
    pos = Ff.window_frame(clip(F=90, seed=4, scale=0.2))
    p = pos.numpy()
    env = [0.0] + [sum(np.linalg.norm(p[t, j] - p[t - 1, j]) for j in range(24)) for t in range(1, len(p))]
    order = int(round(Ff.FACT_ORDER_S * FPS))
    ref = [t for t in range(order, len(env) - order)
           if all(env[t] < env[u] for u in range(t - order, t + order + 1) if u != t)]
    got = Ff.motion_beats(pos, FPS, "fact")
    assert set(ref) <= set(got.tolist())  # argrelextrema also counts minima near the ends (mode clip)
    assert all(not (order <= t < len(env) - order) or t in ref for t in got)


def test_beat_align_class_on_a_known_beat():
    """The class end to end (librosa's beats on a click track's log-mel): motion whose speed dips on the clicks
    scores higher than the same motion shifted by half a beat."""
    fps, F, period = 60.0, 360, 30
    mel = np.full((F, 128), -10.0)
    mel[::period] = 0.0  # a broadband click every half second
    t = torch.arange(F, dtype=torch.float64)
    x = clip(F=F, seed=5, scale=0.0)
    speed_dip = torch.sin(np.pi * t / period) ** 2  # speed 0 on the clicks
    x[:, : sk.J, 0] += torch.cumsum(0.01 * speed_dip, 0)[:, None]
    shifted = torch.roll(x, period // 2, dims=0)
    scores = {}
    for name, motion in (("aligned", x), ("shifted", shifted)):
        m = Fc.BeatAlign("fact", fps)
        m.update(motion[None], torch.as_tensor(mel)[None])
        scores[name] = float(m.compute())
    assert scores["aligned"] > scores["shifted"]


# --- PFC and foot skating --------------------------------------------------------------------------


def ref_pfc(p: np.ndarray, fps: float) -> float:
    S = {n: i for i, n in enumerate(Ff.SMPL_NAMES)}
    total = 0.0
    for t in range(1, len(p) - 1):
        a = (p[t + 1, 0] - 2 * p[t, 0] + p[t - 1, 0]) * fps**2
        a[1] = max(a[1], 0.0)
        feet = ("lankle", "ltoes", "rankle", "rtoes")
        v = [np.linalg.norm((p[t + 1, S[j]] - p[t, S[j]])[[0, 2]]) * fps for j in feet]
        total += min(v[0], v[1]) * min(v[2], v[3]) * np.linalg.norm(a) / Ff.GRAVITY
    return total / (len(p) - 2)


def test_pfc_matches_a_loop_and_a_still_pose_scores_zero():
    pos = Ff.window_frame(clip(F=50, seed=6, scale=0.2))
    assert Ff.pfc(pos, FPS) == pytest.approx(ref_pfc(pos.numpy(), FPS), rel=1e-9)
    still = clip(F=50, seed=6, scale=0.0)[:1].expand(50, -1, -1)
    assert Ff.pfc(Ff.window_frame(still), FPS) == 0.0


def test_pfc_does_not_depend_on_clip_length_for_a_periodic_motion():
    """EDGE's max-normalisation made a clip's score depend on its length; ours is a per-frame mean."""
    x = clip(F=240, seed=7, scale=0.0)
    t = torch.arange(240, dtype=torch.float64)
    x[:, : sk.J, 0] += 0.05 * torch.sin(2 * np.pi * t / 30)[:, None]  # everything sways, period 1 s
    x[:, : sk.J, 1] += 0.05 * torch.cos(2 * np.pi * t / 30)[:, None]
    one, four = Ff.pfc(Ff.window_frame(x[:31]), FPS), Ff.pfc(Ff.window_frame(x[:121]), FPS)
    assert one > 0 and four == pytest.approx(one, rel=0.05)


def ref_skating(p: np.ndarray, fps: float) -> float:
    S = {n: i for i, n in enumerate(Ff.SMPL_NAMES)}
    k = int(round(Ff.SKATE_WINDOW_S * fps)) | 1
    floor = p[..., 1].min()
    feet = [S["ltoes"], S["rtoes"]]
    v = np.array([[np.linalg.norm((p[t + 1, j] - p[t, j])[[0, 2]]) * fps for j in feet] for t in range(len(p) - 1)])
    n, skate = len(v), 0
    for t in range(n):
        lo, hi = max(0, t - k // 2), min(n, t + k // 2 + 1)
        any_foot = False
        for f, j in enumerate(feet):
            contact = p[t, j, 1] - floor < Ff.SKATE_HEIGHT_M and p[t + 1, j, 1] - floor < Ff.SKATE_HEIGHT_M
            if contact and v[t, f] > Ff.SKATE_SPEED_M_S and v[lo:hi, f].mean() > Ff.SKATE_SPEED_M_S:
                any_foot = True
        skate += any_foot
    return skate / n


def test_foot_skating_matches_a_loop():
    x = clip(F=60, seed=8, scale=0.0)
    t = torch.arange(60, dtype=torch.float64)
    toe = sk.JOINT_INDEX["l_toe"]
    x[:, toe, 0] += 0.03 * t * (t < 30)  # slides at 0.9 m/s for a second, then stops
    pos = Ff.window_frame(x)
    # put the floor at the left toe: lower every other joint's height a little above it
    ref = ref_skating(pos.numpy(), FPS)
    assert Ff.foot_skating(pos, FPS) == pytest.approx(ref, abs=TOL)
    still = Ff.window_frame(clip(F=60, seed=8, scale=0.0)[:1].expand(60, -1, -1))
    assert Ff.foot_skating(still, FPS) == 0.0


# --- the violin papers' measures -------------------------------------------------------------------


def test_pck_and_bone_error_match_loops():
    p, t = clip(F=6, seed=9), clip(F=6, seed=10)
    pck, bone = Ff.pck(p, t, 0.1).numpy(), Ff.bone_length_error(p, t).numpy()
    P, T = p.numpy(), t.numpy()
    for f in range(6):
        side = max(T[f, : sk.J, a].max() - T[f, : sk.J, a].min() for a in range(3))
        ok = [np.linalg.norm(P[f, j] - T[f, j]) <= 0.1 * side for j in range(sk.J)]
        assert pck[f] == pytest.approx(np.mean(ok), abs=TOL)
        err = [abs(np.linalg.norm(P[f, c] - P[f, q]) - np.linalg.norm(T[f, c] - T[f, q])) for q, c in sk.BONES]
        assert bone[f] == pytest.approx(1000 * np.mean(err), rel=1e-12)


def test_bow_attacks_and_their_f1_by_hand():
    x = clip(F=20, seed=11, scale=0.0)[:1].expand(20, -1, -1).clone()
    w = sk.JOINT_INDEX["r_wrist"]
    # the bow hand moves +x for frames 1..5, stops at 6, moves -x for 7..12, then +x again
    v = [0] + [1] * 5 + [0] + [-1] * 6 + [1] * 7
    x[:, w, 0] += 0.01 * torch.cumsum(torch.tensor(v, dtype=torch.float64), 0)
    ev = Ff.bow_attacks(x)
    assert ev[0].tolist() == [7, 13] and ev[1].tolist() == [] and ev[2].tolist() == []
    assert Ff.match_events(np.array([8, 30]), np.array([7, 13]), 3) == (1, 1, 1)
    m = Fc.BowAttackF1(FPS)
    m.update(x[None], x[None])
    assert float(m.compute()) == 1.0
    late = torch.roll(x, 5, dims=0)
    late[:5] = x[:1]
    m = Fc.BowAttackF1(FPS)  # five frames late: 12 and 18 against 7 and 13; only 12 is within ±3 of one
    m.update(late[None], x[None])
    assert float(m.compute()) == pytest.approx(2 * 1 / (2 * 1 + 1 + 1))


def test_sample_diversity_by_hand_and_across_runs():
    a = clip(F=10, seed=12)
    b = a + torch.tensor([0.3, 0.4, 0.0], dtype=torch.float64)
    assert Ff.sample_diversity([a, b]) == pytest.approx(0.5, rel=1e-12)
    m = Fc.SampleDiversity()
    idx = torch.tensor([0])
    m.update(a[None], idx)
    m.reset()  # a new seed run keeps the samples
    m.update(b[None], idx)
    assert float(m.compute()) == pytest.approx(0.5, rel=1e-6)  # clips are kept in float32


def test_classes_accumulate_as_the_functional_forms():
    xs = [clip(F=40, seed=s, scale=0.2) for s in range(4)]
    m = Fc.PFC(FPS)
    m.update(torch.stack(xs[:2]))
    m.update(torch.stack(xs[2:]))
    ref = np.mean([Ff.pfc(Ff.window_frame(x), FPS) for x in xs])
    assert float(m.compute()) == pytest.approx(ref, rel=1e-12)
    real = Fc.features_of("k", torch.stack(xs), None, FPS)
    fid = Fc.FID("k", FPS, real, n_boot=10)
    fid.update(torch.stack(xs[:3]))
    got = fid.compute()
    assert float(got["fid"]) == pytest.approx(Ff.fid(real.numpy(), real[:3].numpy()), rel=1e-9)


def test_a_masked_window_counts_with_its_leading_valid_run():
    x = torch.stack([clip(F=40, seed=0, scale=0.2), clip(F=40, seed=1, scale=0.2)])
    mask = torch.ones(2, 40, dtype=torch.bool)
    mask[1, 25:] = False
    m = Fc.PFC(FPS)
    m.update(x, mask)
    ref = (Ff.pfc(Ff.window_frame(x[0]), FPS) + Ff.pfc(Ff.window_frame(x[1, :25]), FPS)) / 2
    assert float(m.compute()) == pytest.approx(ref, rel=1e-12)


# --- bad input: clips shorter than a measure's window -----------------------------------------------


@pytest.mark.parametrize("make, frames", [
    (lambda: Fc.FID("k", FPS, torch.zeros(3, 72)), 4),
    (lambda: Fc.BeatAlign("bailando", FPS), 8),
    (lambda: Fc.PFC(FPS), 2),
    (lambda: Fc.FootSkating(FPS), 8),
])  # fmt: skip
def test_a_measure_refuses_clips_shorter_than_its_window(make, frames):
    m = make()
    x = clip(F=frames)[None]
    args = (x, torch.zeros(1, frames, 128)) if isinstance(m, Fc.BeatAlign) else (x,)
    with pytest.raises(ValueError, match="shorter than its window") as err:
        m.update(*args)
    assert "\n" not in str(err.value)


def test_kinetic_features_refuse_a_short_clip():
    with pytest.raises(ValueError, match=r"^kinetic features: clips of 4 frames are shorter than its window of 5"):
        Ff.kinetic_features(torch.zeros(4, 24, 3), FPS)


# --- sanity on the ground truth, the scorer and the option ----------------------------------------


def test_the_mean_pose_of_synthetic_takes_has_pfc_and_foot_skating_zero(smoke_dataset):
    from violin_lightning import geometry
    from violin_lightning.data.take import Take

    take = Take.load(sorted(p for p in smoke_dataset.iterdir() if p.is_dir())[0])
    x = torch.as_tensor(geometry.to_model_tensor(take.joints, take.bow, take.violin), dtype=torch.float64)
    mean = x.mean(0, keepdim=True).expand_as(x)
    assert Ff.pfc(Ff.window_frame(mean), take.fps) == 0.0
    assert Ff.foot_skating(Ff.window_frame(mean), take.fps) == 0.0
    assert Ff.pfc(Ff.window_frame(x), take.fps) > 0.0  # the take itself moves


def test_the_field_scorer_rides_on_the_motion_scorer():
    from violin_lightning.metrics.scorer import MotionScorer

    xs = torch.stack([clip(F=60, seed=s, scale=0.2) for s in range(3)]).float()
    batch = {"motion": xs, "midi": torch.zeros(3, 60, 3, 48), "mask": torch.ones(3, 60, dtype=torch.bool),
             "mel": torch.randn(3, 60, 128), "index": torch.arange(3)}  # fmt: skip
    real = {k: Fc.features_of(k, xs, None, FPS) for k in Fc.FEATURES}
    scorer = MotionScorer(FPS, 55, oracle=False)
    scorer.attach_field(Fc.FieldScorer(FPS, real, n_boot=5))
    scorer.update(xs, batch)
    out = scorer.compute()
    assert set(Fc.FIELD_KEYS) <= set(out)
    assert out["l1_part_body"] == 0.0 and out["pck"] == 1.0 and out["bone_error_mm"] == 0.0
    assert out["bow_attack_f1"] == 1.0 and out["fid_k"] == pytest.approx(0.0, abs=1e-8)
    assert "l1" in out  # Table 1's measures are unchanged beside them
    scorer.reset()
    scorer.update(xs + 0.01, batch)  # a second seed run: one pair per window
    assert scorer.field.sample_diversity() == pytest.approx(0.01 * 3**0.5, rel=1e-5)


@pytest.mark.parametrize("value, ok", [("table1", True), ("field", True), ("fid", False)])
def test_measures_is_checked(tmp_path, value, ok):
    from omegaconf import open_dict

    from tests.conftest import compose_config
    from violin_lightning import validate
    from violin_lightning.errors import InputError

    cfg = compose_config("evaluate", tmp_path, [f"measures={value}", "protocol=takes"])
    with open_dict(cfg):
        cfg.protocol = "windows"
    try:
        validate.check_evaluate(cfg)
    except InputError as err:
        assert not ok or not str(err).startswith("measures")  # a valid value passes; a later check may not
        if not ok:
            assert str(err).startswith("measures must be one of table1, field") and "\n" not in str(err)
        return
    assert ok


def test_measures_field_needs_the_window_protocol(tmp_path):
    from tests.conftest import compose_config
    from violin_lightning import validate
    from violin_lightning.errors import InputError

    cfg = compose_config("evaluate", tmp_path, ["measures=field", "protocol=takes"])
    with pytest.raises(InputError, match="measures=field scores the test windows"):
        validate.check_evaluate(cfg)
