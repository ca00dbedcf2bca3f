"""A hand-built take of a standing violinist holding the violin and bow: a fixture for tests and
the documentation figure (not the synthetic violinist, which lives in :mod:`.synthetic`).

World frame (metres): z up, the performer faces +y, x points to the performer's right, the
floor is z = 0 and the pelvis stands about 1 m above it. This is the frame that
:func:`violin_lightning.geometry.anchor_to_world` puts generated motion in (pelvis at the
origin), shifted up by the pelvis height.

Posture:

* The violin lies on the left collarbone under the jaw, the scroll 40° left of forward and 15°
  above horizontal, rolled 25° toward the bow side (the top plate faces up and to the right).
* The bow crosses the A string 30 mm from the bridge at the middle of the hair, inclined for the
  A string, its frog on the E side in the right hand; it makes one slow down-bow over the take
  (10 cm of hair, from 27.5 to 37.5 cm from the frog, eased in and out).
* The left hand is in first position: the four fingertips hover 8 mm above the A string over
  the stops of B4, C#5, D5 and E5; the thumb lies on the G side of the neck; the elbow is under
  the instrument.
* The right hand holds the frog: thumb under the stick, fingers draped over it, the little
  finger curved on top.
* A little smooth motion: the upper body sways ±1.5° about the vertical and breathes, and the
  feet stay planted.

Audio is a quiet 440 Hz sine; the MIDI is one A4 note (the open A string) spanning the take.
"""

from __future__ import annotations

import numpy as np
import pretty_midi

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.take import Take

#: Body joints in the world at rest (metres; z up, facing +y, x to the performer's right).
_BODY_REST: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.0, 0.0, 1.00),
    "spine1": (0.0, 0.0, 1.10),  # straight above the pelvis: the pelvis frame is upright
    "spine2": (0.0, -0.015, 1.22),
    "spine3": (0.0, -0.01, 1.34),
    "neck": (-0.01, 0.0, 1.48),
    "l_hip": (-0.09, 0.0, 0.95),
    "r_hip": (0.09, 0.0, 0.95),
    "l_knee": (-0.11, 0.03, 0.53),
    "r_knee": (0.12, 0.0, 0.53),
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
UPPER_ARM = 0.30  #: shoulder to elbow (m)
FOREARM = 0.26  #: elbow to wrist (m)

#: Violin placement: the back plate under the lower bout, at this local point, rests here (world).
_VIOLIN_REST_LOCAL = np.array([-0.12, 0.0, ins.BODY_TOP_Z - 0.040])
_VIOLIN_REST_WORLD = np.array([-0.085, 0.07, 1.47])
_VIOLIN_YAW_DEG = 40.0  # scroll left of forward
_VIOLIN_PITCH_DEG = 15.0  # scroll above horizontal
_VIOLIN_ROLL_DEG = 25.0  # top plate rolled toward the bow side
#: The chinrest (violin frame), left of the tailpiece, where the jaw rests.
_CHINREST_LOCAL = np.array([-0.135, 0.045, ins.BODY_TOP_Z + 0.022])

#: Bow: string (A), bow-bridge distance, contact coordinate along the hair, stick tilt toward the
#: scroll (the inclination is the A string's, ``instrument.STRING_INCLINATION_DEG``).
_BOW_STRING = 2
_BOW_BETA = 0.030
_BOW_CONTACT = 0.5 * ins.HAIR_LENGTH
_BOW_STROKE = 0.05  # half the stroke length (m)
_BOW_TILT_DEG = 12.0


def violin_rest_rotation() -> np.ndarray:
    """The violin's rotation ``[3, 3]`` at rest (columns: violin x, y, z in the world)."""
    yaw, pitch = np.deg2rad(_VIOLIN_YAW_DEG), np.deg2rad(_VIOLIN_PITCH_DEG)
    scroll = np.array([-np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), np.sin(pitch)])
    frame = geometry.frame_from_axes(scroll, np.array([0.0, 0.0, 1.0]))
    # Rolling about +x moves the plate normal z toward -y, the E side: toward the bow.
    return frame @ geometry.rotation_x(np.deg2rad(_VIOLIN_ROLL_DEG))


def bow_in_violin(contact: float | np.ndarray = _BOW_CONTACT) -> np.ndarray:
    """The bow pose ``[..., 4, 3]`` in the violin frame with the A string touching the hair at
    ``contact`` metres from the frog (scalar or array), built with :func:`instrument.bow_pose`: the
    A string's inclination, ``_BOW_BETA`` from the bridge, the stick tilted toward the scroll. The
    hair runs from the frog (E side, in the right hand) toward the G side (+y)."""
    contact = np.asarray(contact, dtype=np.float64)
    C = ins.contact_point(_BOW_STRING, _BOW_BETA)
    psi = np.deg2rad(ins.STRING_INCLINATION_DEG[_BOW_STRING])
    return ins.bow_pose(
        np.broadcast_to(C, (*contact.shape, 3)),
        np.full(contact.shape, psi),
        contact,
        tilt=np.full(contact.shape, np.deg2rad(_BOW_TILT_DEG)),
    )


# --- hands --------------------------------------------------------------------------------------


def _arc_chain(
    base: np.ndarray, tip: np.ndarray, bulge: np.ndarray, lengths: tuple[float, ...]
) -> np.ndarray:
    """Joints of a curled digit from ``base`` to ``tip`` (both included): the joints lie on a circular
    arc in the plane of the chord and ``bulge`` (the dorsal side), at arc lengths proportional to the
    bone ``lengths``. The arc's length is ``sum(lengths)``; a chord that long or longer gives a line."""
    chord = tip - base
    c = float(np.linalg.norm(chord))
    total = float(sum(lengths))
    u = chord / c
    n = bulge - np.dot(bulge, u) * u
    n = n / np.linalg.norm(n)
    cum = np.concatenate([[0.0], np.cumsum(lengths)]) / total
    if c >= 0.999 * total:
        return base + cum[:, None] * chord
    # Solve sin(h)/h = c/total for the half angle h in (0, pi) by bisection.
    lo, hi = 1e-6, np.pi - 1e-6
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.sin(mid) / mid > c / total:
            lo = mid
        else:
            hi = mid
    h = 0.5 * (lo + hi)
    r = c / (2.0 * np.sin(h))
    centre = base + 0.5 * chord - r * np.cos(h) * n  # the arc bulges toward +n
    a0 = base - centre
    # Rotate a0 by angles 0..2h about n × u: from the base over the bulge to the tip (also for arcs
    # longer than a half circle).
    axis = np.cross(n, u)
    pts = []
    for f in cum:
        ang = 2.0 * h * f
        v = a0 * np.cos(ang) + np.cross(axis, a0) * np.sin(ang) + axis * np.dot(axis, a0) * (1 - np.cos(ang))
        pts.append(centre + v)
    return np.array(pts)


_FINGER_LENGTHS = {
    "index": (0.045, 0.025, 0.020),
    "middle": (0.050, 0.030, 0.022),
    "ring": (0.047, 0.028, 0.021),
    "little": (0.037, 0.021, 0.018),
}
_THUMB_LENGTHS = (0.045, 0.033, 0.028)


def _assemble_hand(
    wrist: np.ndarray,
    mcp: dict[str, np.ndarray],
    tips: dict[str, np.ndarray],
    finger_bulge: np.ndarray,
    thumb_cmc: np.ndarray,
    thumb_tip: np.ndarray,
    thumb_bulge: np.ndarray,
    palm_normal: np.ndarray,
) -> dict[str, np.ndarray]:
    """Hand-local joint name -> point, plus ``"wrist"``."""
    out: dict[str, np.ndarray] = {"wrist": wrist}
    thumb = _arc_chain(thumb_cmc, thumb_tip, thumb_bulge, _THUMB_LENGTHS)
    for j, p in zip(sk.THUMB_JOINTS, thumb):
        out[f"thumb_{j}"] = p
    for f in sk.FINGERS:
        chain = _arc_chain(mcp[f], tips[f], finger_bulge, _FINGER_LENGTHS[f])
        for j, p in zip(sk.FINGER_JOINTS, chain):
            out[f"{f}_{j}"] = p
    pn = palm_normal / np.linalg.norm(palm_normal)
    out["palm_index_base"] = wrist + 0.22 * (mcp["index"] - wrist) + 0.008 * pn
    out["palm_little_base"] = wrist + 0.22 * (mcp["little"] - wrist) + 0.008 * pn
    centre = 0.5 * wrist + 0.25 * (mcp["middle"] + mcp["ring"])
    out["palm_centre"] = centre + 0.012 * pn
    out["hand_back"] = centre - 0.018 * pn
    return out


def left_hand_in_violin() -> dict[str, np.ndarray]:
    """The left hand in first position, in the violin frame (name -> point; ``"wrist"`` included)."""
    s = _BOW_STRING  # the fingers hover over the A string
    hover = np.array([0.0, 0.0, 0.008])
    stops = {"index": 2, "middle": 4, "ring": 5, "little": 7}
    tips = {f: ins.stop_point(s, n) + hover for f, n in stops.items()}
    # Knuckles below the fingerboard on the E side (-y), along the neck.
    mcp = {
        "index": np.array([0.306, -0.038, -0.052]),
        "middle": np.array([0.288, -0.041, -0.055]),
        "ring": np.array([0.270, -0.041, -0.056]),
        "little": np.array([0.253, -0.038, -0.056]),
    }
    wrist = np.array([0.262, -0.050, -0.135])
    return _assemble_hand(
        wrist,
        mcp,
        tips,
        finger_bulge=np.array([0.0, -1.0, 0.8]),
        thumb_cmc=np.array([0.270, -0.030, -0.112]),
        thumb_tip=np.array([0.296, 0.016, -0.040]),
        thumb_bulge=np.array([0.3, 0.2, -1.0]),
        palm_normal=np.array([0.0, 1.0, 0.0]),
    )


def right_hand_in_bow() -> dict[str, np.ndarray]:
    """The right hand holding the frog, in the bow frame (x toward the tip, z toward the stick,
    y = z × x toward the player); name -> point, ``"wrist"`` included."""
    mcp = {
        "index": np.array([0.062, 0.026, 0.058]),
        "middle": np.array([0.042, 0.030, 0.062]),
        "ring": np.array([0.023, 0.029, 0.060]),
        "little": np.array([0.006, 0.025, 0.054]),
    }
    tips = {
        "index": np.array([0.088, -0.020, 0.010]),
        "middle": np.array([0.048, -0.016, 0.004]),
        "ring": np.array([0.024, -0.014, 0.008]),
        "little": np.array([0.004, 0.000, 0.030]),
    }
    wrist = np.array([0.005, 0.075, 0.115])
    return _assemble_hand(
        wrist,
        mcp,
        tips,
        finger_bulge=np.array([0.0, -0.6, 1.0]),
        thumb_cmc=np.array([0.012, 0.060, 0.070]),
        thumb_tip=np.array([0.024, 0.004, 0.009]),
        thumb_bulge=np.array([0.6, 0.6, -0.4]),
        palm_normal=np.array([0.0, -0.6, -1.0]),
    )


def _two_link_elbow(shoulder: np.ndarray, wrist: np.ndarray, pole: np.ndarray) -> np.ndarray:
    """Elbow positions ``[F, 3]`` for a two-bone arm (``UPPER_ARM``, ``FOREARM``) from shoulder to
    wrist (``[F, 3]``), bending toward ``pole`` (a world direction). Out-of-reach wrists straighten
    the arm along the shoulder-wrist line."""
    d = wrist - shoulder
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / dist
    dc = np.clip(dist, abs(UPPER_ARM - FOREARM) + 1e-6, UPPER_ARM + FOREARM - 1e-9)
    a = (UPPER_ARM**2 - FOREARM**2 + dc**2) / (2 * dc)  # along the shoulder-wrist line
    h = np.sqrt(np.maximum(UPPER_ARM**2 - a**2, 0.0))
    p = pole - (pole * u).sum(-1, keepdims=True) * u
    p = p / np.linalg.norm(p, axis=-1, keepdims=True)
    return shoulder + a * u + h * p


# --- the take -----------------------------------------------------------------------------------


def rest_pose_arrays(n_frames: int = 60, fps: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(joints [F,73,3], bow [F,4,3], violin [F,4,3])`` float64 in the world (see module doc)."""
    t = np.arange(n_frames) / fps
    T = max(n_frames / fps, 1e-9)
    F = n_frames

    # Upper-body sway: a yaw about the vertical through the pelvis, plus breathing (rise of the chest).
    yaw = np.deg2rad(1.5) * np.sin(2 * np.pi * 0.4 * t)
    Rs = geometry.rotation_z(yaw)  # [F,3,3]
    pelvis0 = np.array(_BODY_REST["pelvis"])
    breath = 0.003 * np.sin(2 * np.pi * 0.25 * t)

    def sway(p: np.ndarray, weight: float = 1.0, lift: float = 0.0) -> np.ndarray:
        """World points ``[3]`` or ``[N,3]`` -> ``[F, ..., 3]`` under the sway (``weight`` of the yaw)."""
        R = geometry.rotation_z(weight * yaw)
        q = np.einsum("fij,...j->f...i", R, np.asarray(p) - pelvis0) + pelvis0
        q[..., 2] += (lift * breath).reshape((F,) + (1,) * (q.ndim - 2))
        return q

    joints = np.full((F, sk.J, 3), np.nan)
    legs = {"l_knee": 0.5, "r_knee": 0.5, "l_ankle": 0.0, "r_ankle": 0.0, "l_heel": 0.0, "r_heel": 0.0,
            "l_toe": 0.0, "r_toe": 0.0}  # fmt: skip
    chest = ("spine3", "neck", "l_clavicle", "r_clavicle", "l_shoulder", "r_shoulder")
    for name, p in _BODY_REST.items():
        w = legs.get(name, 1.0)
        lift = 1.0 if name in chest else (0.5 if name == "spine2" else 0.0)
        joints[:, sk.JOINT_INDEX[name]] = sway(np.array(p), w, lift)

    # Violin: rigid with the chest.
    Rv0 = violin_rest_rotation()
    tv0 = _VIOLIN_REST_WORLD - Rv0 @ _VIOLIN_REST_LOCAL
    Rv = np.einsum("fij,jk->fik", Rs, Rv0)
    tv = sway(tv0, 1.0, 1.0)
    violin = geometry.make_pose(Rv, tv)

    # Head: the jaw on the chinrest, turned toward the scroll and tilted left.
    chin = geometry.points_to_world(_CHINREST_LOCAL[None], violin)[:, 0]
    # "head" is the centre of the skull, about 9 cm above and 3 cm behind the jaw.
    head_off = np.array([0.030, -0.030, 0.085])
    top_dir = np.array([-0.30, 0.18, 0.94])
    top_dir = top_dir / np.linalg.norm(top_dir)
    joints[:, sk.JOINT_INDEX["head"]] = chin + np.einsum("fij,j->fi", Rs, head_off)
    joints[:, sk.JOINT_INDEX["head_top"]] = joints[:, sk.JOINT_INDEX["head"]] + np.einsum(
        "fij,j->fi", Rs, 0.11 * top_dir
    )

    # Bow: one slow down-bow about the middle of the hair, at rest at both ends (a raised-cosine
    # ease), so the motion plays exactly one note, like the MIDI.
    contact = _BOW_CONTACT - _BOW_STROKE * np.cos(np.pi * t / T)
    bow = geometry.pose_to_world(bow_in_violin(contact), violin)

    # Hands: rigid in the violin (left) and bow (right) frames.
    for side, hand, pose in (("l", left_hand_in_violin(), violin), ("r", right_hand_in_bow(), bow)):
        names = list(hand)
        pts = geometry.points_to_world(np.stack([hand[n] for n in names])[None].repeat(F, 0), pose)
        for k, n in enumerate(names):
            joints[:, sk.JOINT_INDEX[f"{side}_{n}"]] = pts[:, k]

    # Arms: two-bone IK from the shoulder to the wrist.
    poles = {"l": np.array([0.35, -0.25, -1.0]), "r": np.array([0.6, -0.3, -1.0])}
    for side in ("l", "r"):
        sh = joints[:, sk.JOINT_INDEX[f"{side}_shoulder"]]
        wr = joints[:, sk.JOINT_INDEX[f"{side}_wrist"]]
        joints[:, sk.JOINT_INDEX[f"{side}_elbow"]] = _two_link_elbow(
            sh, wr, np.broadcast_to(poles[side], sh.shape)
        )

    assert np.isfinite(joints).all()
    return joints, bow, violin


def rest_pose_take(n_frames: int = 60, fps: int = 60, sample_rate: int = 24000) -> Take:
    """A valid :class:`~violin_lightning.data.take.Take` of the rest pose (see module doc): ``n_frames``
    frames at ``fps``, a quiet 440 Hz sine (amplitude 0.05) of ``round(n_frames / fps * sample_rate)``
    samples, and one A4 note (velocity 64) from 0 to the end of the take."""
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    joints, bow, violin = rest_pose_arrays(n_frames, fps)
    duration = n_frames / fps
    n_samples = int(round(duration * sample_rate))
    audio = (0.05 * np.sin(2 * np.pi * 440.0 * np.arange(n_samples) / sample_rate)).astype(np.float32)
    pm = pretty_midi.PrettyMIDI(initial_tempo=120.0)
    inst = pretty_midi.Instrument(program=40, name="violin")
    inst.notes.append(pretty_midi.Note(velocity=64, pitch=69, start=0.0, end=float(duration)))
    pm.instruments.append(inst)
    return Take(
        joints=joints.astype(np.float32),
        violin=violin.astype(np.float32),
        bow=bow.astype(np.float32),
        audio=audio,
        sample_rate=int(sample_rate),
        midi=pm,
        performer="rest_pose",
        piece="open_a",
        fps=int(fps),
        source="rest_pose",
        name="rest_pose",
    )
