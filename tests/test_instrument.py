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
