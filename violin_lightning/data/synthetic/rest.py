"""The violinist at rest: one home for every rest constant of the body, the hands and the violin's
place on the body.

The synthetic violinist moves from this posture (scaled by each performer's height); the hand-built
rest-pose fixture (:mod:`violin_lightning.data.rest_pose`) stands in it, and the BVH writer takes its
skeleton's bone directions from that fixture (:func:`violin_lightning.export.default_rest`).

World frame (metres): z up, the performer faces +y, x points to the performer's right, the floor is
z = 0. Hand points are in the violin frame (left hand) and in the bow frame (right hand: x toward
the tip, z toward the stick, y toward the player).
"""

from __future__ import annotations

import numpy as np

from violin_lightning import instrument as ins

# --- the body -------------------------------------------------------------------------------------

#: Body joints at rest in the world. The knees are not listed: they follow from the hips and the
#: ankles by :data:`THIGH` and :data:`SHIN`, bending toward :data:`KNEE_POLE`.
BODY_REST: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.0, 0.0, 1.00),
    "spine1": (0.0, -0.01, 1.10),
    "spine2": (0.0, -0.015, 1.22),
    "spine3": (0.0, -0.01, 1.34),
    "neck": (-0.01, 0.0, 1.48),
    "l_hip": (-0.09, 0.0, 0.95),
    "r_hip": (0.09, 0.0, 0.95),
    "l_ankle": (-0.13, 0.01, 0.09),
    "r_ankle": (0.15, -0.03, 0.09),
    "l_heel": (-0.13, -0.05, 0.03),
    "r_heel": (0.16, -0.09, 0.03),
    "l_toe": (-0.18, 0.14, 0.02),
    "r_toe": (0.21, 0.08, 0.02),
    "l_clavicle": (-0.03, 0.02, 1.44),
    "r_clavicle": (0.03, 0.02, 1.44),
    "l_shoulder": (-0.17, 0.02, 1.43),
    "r_shoulder": (0.18, 0.0, 1.42),
}
#: Hip to knee and knee to ankle (m).
THIGH, SHIN = 0.43, 0.44
#: Shoulder to elbow and elbow to wrist (m).
UPPER_ARM, FOREARM = 0.30, 0.27
#: The knees bend forward (a world direction).
KNEE_POLE = np.array([0.0, 1.0, 0.0])
#: The left elbow hangs under the instrument; the right elbow's direction before it rises with the
#: string the bow plays (both in the torso's frame).
L_ELBOW_POLE = np.array([0.35, -0.25, -1.0])
R_ELBOW_POLE = np.array([0.9, -0.6, -0.6])

# --- the violin on the body, the head on the violin ---------------------------------------------

#: The violin's back under the lower bout (violin frame) rests on the collarbone here (world).
VIOLIN_REST_LOCAL = np.array([-0.12, 0.0, ins.BODY_TOP_Z - 0.040])
VIOLIN_REST_WORLD = np.array([-0.085, 0.07, 1.47])
#: The chinrest (violin frame), left of the tailpiece, where the jaw rests.
CHINREST_LOCAL = np.array([-0.135, 0.045, ins.BODY_TOP_Z + 0.022])
#: The centre of the skull from the jaw on the chinrest (torso frame), and the way to the top of the
#: head (a unit vector) and its length (m).
HEAD_FROM_CHIN = np.array([0.035, -0.030, 0.075])
HEAD_TOP_DIR = np.array([-0.30, 0.22, 0.93]) / np.linalg.norm([-0.30, 0.22, 0.93])
HEAD_TOP_LENGTH = 0.15

# --- the hands ------------------------------------------------------------------------------------

#: Bone lengths of the fingers (proximal, middle, distal) and of the thumb (m).
FINGER_LENGTHS = {
    "index": (0.045, 0.025, 0.020),
    "middle": (0.050, 0.030, 0.022),
    "ring": (0.047, 0.028, 0.021),
    "little": (0.037, 0.021, 0.018),
}
THUMB_LENGTHS = (0.045, 0.033, 0.028)

#: The left hand in first position (hand base :data:`L_BASE_REF` semitones), violin frame: the
#: knuckles below the fingerboard on the E side, the wrist, the thumb along the G side of the neck.
L_MCP = {
    "index": np.array([0.306, -0.030, -0.036]),
    "middle": np.array([0.288, -0.033, -0.039]),
    "ring": np.array([0.270, -0.033, -0.040]),
    "little": np.array([0.254, -0.030, -0.040]),
}
L_WRIST = np.array([0.262, -0.048, -0.122])
L_THUMB_CMC = np.array([0.270, -0.030, -0.100])
L_THUMB_TIP = np.array([0.296, 0.016, -0.040])
L_BASE_REF = 2.0
#: The dorsal side the left fingers and thumb curl toward, and the palm's normal (violin frame).
L_FINGER_BULGE = np.array([0.0, -1.0, 0.8])
L_THUMB_BULGE = np.array([0.3, 0.2, -1.0])
L_PALM_NORMAL = np.array([0.0, 1.0, 0.0])

#: The right hand on the frog, bow frame: knuckles over the stick, fingertips draped over it, the
#: thumb under it.
R_MCP = {
    "index": np.array([0.062, 0.026, 0.058]),
    "middle": np.array([0.042, 0.030, 0.062]),
    "ring": np.array([0.023, 0.029, 0.060]),
    "little": np.array([0.006, 0.025, 0.054]),
}
R_TIP = {
    "index": np.array([0.088, -0.020, 0.010]),
    "middle": np.array([0.048, -0.016, 0.004]),
    "ring": np.array([0.024, -0.014, 0.008]),
    "little": np.array([0.004, 0.000, 0.030]),
}
R_WRIST = np.array([0.005, 0.075, 0.115])
R_THUMB_CMC = np.array([0.012, 0.060, 0.070])
R_THUMB_TIP = np.array([0.024, 0.004, 0.009])
#: The dorsal side the right fingers and thumb curl toward, and the palm's normal (bow frame).
R_FINGER_BULGE = np.array([0.0, -0.6, 1.0])
R_THUMB_BULGE = np.array([0.6, 0.6, -0.4])
R_PALM_NORMAL = np.array([0.0, -0.6, -1.0])
