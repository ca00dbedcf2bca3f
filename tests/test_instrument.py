"""The violin's geometry, fingering, bow geometry and the dynamics map (instrument.py)."""

from __future__ import annotations

import numpy as np
import pytest

from violin_lightning import geometry
from violin_lightning import instrument as ins


def test_stop_position_table():
    # d(n) = L (1 - 2^(-n/12)), L = 328 mm: the textbook table.
    n = np.array([1, 2, 3, 4, 5, 7, 12, 19])
    want_mm = np.array([18.4, 35.8, 52.2, 67.7, 82.3, 109.1, 164.0, 218.5])
    np.testing.assert_allclose(ins.stop_distance(n) * 1000, want_mm, atol=0.06)
    np.testing.assert_allclose(ins.semitones_from_distance(ins.stop_distance(n)), n, atol=1e-9)
    # The octave halves the string.
    assert ins.stop_distance(12) == pytest.approx(ins.STRING_LENGTH / 2)


def test_stop_point_lies_on_the_string():
    B, N = ins.string_endpoints()
    for s in range(4):
        p = ins.stop_point(s, 7)
        d = np.linalg.norm(p - N[s])
        assert d == pytest.approx(ins.stop_distance(7), abs=1e-12)
        # collinear with bridge and nut
        assert np.linalg.norm(np.cross(p - N[s], B[s] - N[s])) < 1e-12


def test_finger_rule():
    # base 2 (first position): A on the G string is finger 1, B-flat/B finger 2, C/C# finger 3, D finger 4.
    assert ins.finger_for([0, 2, 3, 4, 5, 6, 7], 2).tolist() == [0, 1, 2, 2, 3, 3, 4]
    assert ins.finger_for(9, 9) == 1


def test_fingering_plays_every_note_playably():
    rng = np.random.default_rng(0)
    pitches = [(int(p),) for p in rng.integers(55, 96, 60)] + [(62, 69), (64, 71), (67, 74)]
    fing = ins.plan_fingering(pitches)
    for e, ps in enumerate(pitches):
        for j, p in enumerate(sorted(ps)):
            s, n, k = fing.strings[e, j], fing.semitone[e, j], fing.finger[e, j]
            assert ins.OPEN_STRINGS[s] + n == p  # the chosen string and stop sound the pitch
            assert 0 <= n <= ins.MAX_STOP
            if n > 0:
                assert -1 <= n - fing.base[e] <= 6  # inside the hand frame (or a one-semitone extension)
                assert k == ins.finger_for(n, fing.base[e])
            else:
                assert k == 0
        if len(ps) == 2:
            assert fing.strings[e, 1] == fing.strings[e, 0] + 1  # adjacent strings


def test_fingering_stays_in_first_position_for_a_first_position_tune():
    # A D-major scale from D4 to D5: playable in first position without a shift.
    scale = [(p,) for p in (62, 64, 66, 67, 69, 71, 73, 74)]
    fing = ins.plan_fingering(scale)
    assert set(fing.base.tolist()) <= {1, 2}
    assert np.all(np.diff(fing.string) >= 0)  # the strings only go up


def test_fingering_shifts_for_high_notes():
    fing = ins.plan_fingering([(76,), (88,), (93,)])
    assert fing.base[-1] >= 12
    assert fing.string[-1] == 3


def test_fingering_refuses_unplayable_pitch():
    with pytest.raises(ValueError, match="event 1"):
        ins.plan_fingering([(60,), (50,)])
    with pytest.raises(ValueError, match="double stop"):
        ins.plan_fingering([(60, 64, 67)])


@pytest.mark.parametrize("s", [0, 1, 2, 3])
def test_bow_pose_meets_its_string_and_clears_the_others(s):
    beta, a = 0.03, 0.31
    psi = np.deg2rad(ins.STRING_INCLINATION_DEG[s])
    pose = ins.bow_pose(ins.contact_point(s, beta), psi, a, skew=np.deg2rad(3.0), tilt=np.deg2rad(12.0))
    R, t = pose[:3], pose[3]
    assert geometry.rotation_deviation(R) < 1e-12
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert ins.bow_inclination(R) == pytest.approx(psi)
    dist, a_s, beta_s = ins.hair_string_geometry(R[None], t[None])
    assert dist[0, s] < 1e-9
    assert a_s[0, s] == pytest.approx(a, abs=1e-9)
    assert beta_s[0, s] == pytest.approx(beta, abs=1e-9)
    # The other strings pass below the hair line (the hair does not touch them).
    B, _ = ins.string_endpoints()
    b = R[:, 0]
    for o in range(4):
        if o == s:
            continue
        q = B[o] + beta * ins.string_directions()[o]
        k = np.dot(q - t, b)
        assert (t + k * b)[2] > q[2] + 1e-4
    # The stick (bow z) points away from the top plate.
    assert R[2, 2] > 0.9


def test_dynamics_map_inverts_and_is_monotone():
    vel = np.arange(1, 128)
    v, beta = ins.bowing_for_velocity(vel)
    assert np.all(np.diff(v) > 0) and np.all(np.diff(beta) < 0)  # louder: faster and nearer the bridge
    assert v[0] == pytest.approx(ins.SPEED_LO, rel=0.05) and v[-1] == pytest.approx(ins.SPEED_HI)
    np.testing.assert_allclose(ins.velocity_from_bowing(v, beta), vel, atol=0.2)
    # Trading speed for contact point at constant |v|/beta keeps the velocity.
    np.testing.assert_allclose(ins.velocity_from_bowing(0.5 * v, 0.5 * beta), vel, atol=0.2)
    force = ins.bow_force(v, beta)
    assert np.all(np.diff(force) >= 0) and force.min() >= 0.05 and force.max() <= 2.5


def test_press_threshold_splits_two_height_classes():
    rng = np.random.default_rng(1)
    h = np.concatenate([rng.uniform(0.003, 0.006, 300), rng.uniform(0.014, 0.020, 900)])
    thr = ins.press_height_threshold(h)
    assert 0.006 < thr < 0.014
    assert ins.press_height_threshold(rng.uniform(0.014, 0.020, 900)) == np.inf  # one class: no split


def test_estimate_noise_recovers_white_noise():
    rng = np.random.default_rng(2)
    t = np.arange(600) / 60
    smooth = 0.1 * np.sin(2 * np.pi * 0.5 * t)[:, None, None] * np.ones((1, 10, 3))
    for sd in (0.002, 0.01):
        est = ins.estimate_noise(smooth + rng.normal(0, sd, smooth.shape))
        assert est == pytest.approx(sd, rel=0.1)


def test_decode_rejects_bad_shapes():
    with pytest.raises(ValueError, match="77"):
        ins.decode(np.zeros((10, 73, 3)), 60)


def _digest(a) -> str:
    """sha256 (16 hex digits) of an array rounded to 1e-9 (NaN as -999)."""
    import hashlib

    a = np.round(np.nan_to_num(np.asarray(a, np.float64), nan=-999.0), 9)
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


#: The oracle's reading of the first two takes of the smoke dataset, clean and with 3 mm of seeded
#: noise: pitches, onset and offset frames, velocities, frames per string (-1 first), and digests
#: of the notes and the per-frame readings.
DECODE_REFERENCE = {
    ("p0_melody_000_000", "clean"): (
        [79, 79, 63, 71, 76, 77, 69, 62, 60, 59, 55],
        [8, 46, 85, 85, 100, 106, 112, 125, 163, 176, 182],
        [47, 85, 101, 101, 106, 112, 125, 164, 177, 183, 190],
        [74.999937, 81.999887, 80.001526, 80.001526, 81.352069, 86.952438, 87.999854, 83.999884, 90.99985, 81.472033,
         77.319379],
        [21, 27, 50, 14, 91],
        {"notes": "8c2eff6c5408e2ea", "semitone": "c8bb943d128e5bbb", "bow_velocity": "87a0c1c20235fd89",
         "bow_position": "9aa67e9e0173d024", "beta": "349bd357691e5013", "inclination": "4641f6785c3defa7"},
    ),
    ("p0_melody_000_000", "noisy"): (
        [79, 79, 76, 69, 76, 63, 71, 76, 77, 69, 62, 60, 59, 55],
        [7, 46, 82, 85, 85, 88, 88, 100, 106, 112, 124, 163, 176, 182],
        [47, 82, 86, 88, 88, 101, 101, 106, 112, 124, 164, 177, 183, 191],
        [74.054568, 82.014061, 54.371953, 46.095275, 46.095275, 81.31023, 81.31023, 81.562444, 85.132548, 84.563354,
         86.454162, 89.603835, 78.498949, 74.472289],
        [18, 28, 48, 19, 90],
        {"notes": "3b51516bc993836f", "semitone": "db4536cab4a9ca7f", "bow_velocity": "99b8e1ecc7101bbc",
         "bow_position": "5dd6f16795f4d5fc", "beta": "ce78ff39db8e07a5", "inclination": "6fd0a62f791c68ff"},
    ),
    ("p0_melody_000_001", "clean"): (
        [68, 72, 75, 72, 71, 69, 67, 66, 64, 60, 64, 66, 64, 60, 60, 59, 59, 63, 64, 60, 67],
        [8, 8, 34, 46, 53, 60, 72, 84, 97, 110, 117, 123, 129, 136, 148, 154, 161, 167, 173, 180, 180],
        [26, 26, 46, 54, 61, 71, 84, 97, 110, 118, 124, 130, 137, 142, 155, 162, 168, 174, 181, 188, 188],
        [86.00145, 86.00145, 61.926717, 44.50158, 46.317123, 58.609104, 60.748234, 60.094981, 55.637496, 37.099235,
         36.345275, 37.206199, 27.095734, 36.032345, 35.702414, 40.981483, 42.340569, 41.253647, 53.368554, 50.37677,
         50.37677],
        [35, 39, 87, 40, 0],
        {"notes": "fdd7a9481abab11e", "semitone": "351e12c42c4cb3f0", "bow_velocity": "6a74314009eaee51",
         "bow_position": "e6b92daa22a772c5", "beta": "d0123f55d65f15de", "inclination": "2b7ed80ac1a11db7"},
    ),
    ("p0_melody_000_001", "noisy"): (
        [68, 72, 69, 75, 72, 71, 69, 67, 66, 64, 60, 64, 66, 64, 60, 60, 59, 59, 63, 64, 60, 67],
        [7, 7, 32, 37, 46, 53, 60, 70, 84, 97, 110, 117, 124, 130, 136, 148, 155, 161, 167, 173, 180, 180],
        [27, 27, 37, 47, 54, 61, 71, 85, 98, 111, 118, 125, 131, 137, 143, 156, 162, 168, 174, 181, 189, 189],
        [87.615257, 87.615257, 24.201163, 53.811049, 30.181874, 33.573083, 56.401685, 47.286192, 58.755672, 51.070742,
         32.042164, 16.280661, 26.317939, 30.534222, 25.76141, 37.800875, 45.090378, 43.478173, 39.868756, 45.287557,
         49.984048, 49.984048],
        [28, 45, 87, 41, 0],
        {"notes": "dea7895902cbe85b", "semitone": "68891d8066b2b894", "bow_velocity": "9ec569c7eab3bef0",
         "bow_position": "ace3204bf2411e0f", "beta": "ab5b598cb1574003", "inclination": "f2af4625b349b188"},
    ),
}  # fmt: skip


@pytest.mark.parametrize("name,kind", sorted(DECODE_REFERENCE))
def test_decode_reads_the_smoke_takes_as_recorded(smoke_dataset, name, kind):
    """The oracle's whole reading of two synthetic takes (30 fps), clean and noisy, is pinned: the
    notes and every per-frame reading match the values recorded from this version of the decoder."""
    from violin_lightning.data.take import Take

    take = Take.load(smoke_dataset / name)
    x = take.model_tensor()
    if kind == "noisy":
        x = x + np.random.default_rng(0).normal(0, 0.003, x.shape)
    r = ins.decode(x, take.fps)
    pitches, onsets, offsets, velocities, per_string, digests = DECODE_REFERENCE[name, kind]
    assert r.notes[:, 2].astype(int).tolist() == pitches
    assert np.rint(r.notes[:, 0] * take.fps).astype(int).tolist() == onsets
    assert np.rint(r.notes[:, 1] * take.fps).astype(int).tolist() == offsets
    np.testing.assert_allclose(r.notes[:, 3], velocities, rtol=0, atol=1e-6)
    assert np.bincount(r.string + 1, minlength=5).tolist() == per_string
    assert {k: _digest(getattr(r, k)) for k in digests} == digests
