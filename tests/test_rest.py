"""One home for the rest posture (``data/synthetic/rest.py``): the synthetic violinist, the rest-pose
fixture and the BVH writer's skeleton all stand in it. The expected values are the constants of that
one home, never copies."""

from __future__ import annotations

import numpy as np
import pytest

from violin_lightning import export
from violin_lightning import skeleton as sk
from violin_lightning.data.rest_pose import rest_pose_arrays
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import performer_styles, rest, synthesize_take

J = sk.JOINT_INDEX


def _length(joints: np.ndarray, a: str, b: str) -> np.ndarray:
    return np.linalg.norm(joints[..., J[a], :] - joints[..., J[b], :], axis=-1)


def test_the_rest_pose_stands_in_the_rest_posture():
    """At its first frame the fixture's torso has neither turned nor breathed: every body joint of the
    rest posture is where the rest posture puts it, and the limbs have the rest posture's lengths."""
    joints = rest_pose_arrays(1)[0][0]
    assert (np.linalg.norm(joints, axis=-1) > 0.1).all()  # every joint placed (none left at the origin)
    for name, p in rest.BODY_REST.items():
        np.testing.assert_allclose(joints[J[name]], p, atol=1e-12, err_msg=name)
    for side in ("l", "r"):
        assert _length(joints, f"{side}_shoulder", f"{side}_elbow") == pytest.approx(rest.UPPER_ARM, abs=1e-9)
        assert _length(joints, f"{side}_elbow", f"{side}_wrist") == pytest.approx(rest.FOREARM, abs=1e-9)
        assert _length(joints, f"{side}_hip", f"{side}_knee") == pytest.approx(rest.THIGH, abs=1e-9)
        assert _length(joints, f"{side}_knee", f"{side}_ankle") == pytest.approx(rest.SHIN, abs=1e-9)
    # The constants that had drifted in a second copy: the synthetic violinist's values.
    assert joints[J["spine1"]][1] == pytest.approx(-0.01)
    assert rest.FOREARM == 0.27


def test_the_synthetic_violinist_scales_the_rest_posture_by_height():
    """A performer's limbs are the rest posture's, scaled by the performer's height (the arms reach
    the hands by two-bone IK, so every frame within reach has exactly these lengths)."""
    take = synthesize_take(generate_melody(2, 4.0), 3, 1, audio="silent", dtype=np.float64)
    h = performer_styles(6)[3].height
    j = take.joints
    for side in ("l", "r"):
        np.testing.assert_allclose(
            np.median(_length(j, f"{side}_shoulder", f"{side}_elbow")), rest.UPPER_ARM * h
        )
        np.testing.assert_allclose(np.median(_length(j, f"{side}_elbow", f"{side}_wrist")), rest.FOREARM * h)
        np.testing.assert_allclose(_length(j, f"{side}_hip", f"{side}_knee"), rest.THIGH * h, rtol=1e-9)
        np.testing.assert_allclose(_length(j, f"{side}_knee", f"{side}_ankle"), rest.SHIN * h, rtol=1e-9)
        for part in ("ankle", "heel", "toe"):  # the feet stay planted at rest
            want = np.array(rest.BODY_REST[f"{side}_{part}"]) * h
            np.testing.assert_allclose(j[:, J[f"{side}_{part}"]], np.broadcast_to(want, (len(j), 3)))


def test_the_bvh_skeleton_is_the_rest_posture():
    """``export.default_rest`` (the BVH writer's bone directions) is the fixture's first frame: the rest
    posture, with its forearm and spine; another layout has no default."""
    r = export.default_rest(list(sk.JOINTS))
    np.testing.assert_array_equal(r, rest_pose_arrays(1)[0][0])
    np.testing.assert_allclose(r[J["spine1"]], rest.BODY_REST["spine1"], atol=1e-12)
    assert _length(r, "r_elbow", "r_wrist") == pytest.approx(rest.FOREARM, abs=1e-9)
    assert export.default_rest(list(sk.JOINTS[:10])) is None
