"""The body in the world: the torso's sway and breath, the legs, the violin on the collarbone, the
head on the chinrest, the hands carried by the violin and the bow, and the arms reaching them.

The violin rests on the left collarbone and sways (spline noise through random keys, a
loudness-locked swell, a counter-roll toward the bow); the torso turns, leans and breathes; the head
is locked to the chinrest; the feet stay planted and the knees follow the pelvis. Each arm is a
two-bone chain: the left elbow under the instrument, the right elbow's height following the string.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.synthetic import rest
from violin_lightning.data.synthetic.bowing import right_hand
from violin_lightning.data.synthetic.fingers import left_hand
from violin_lightning.data.synthetic.limbs import reach, two_link_elbow
from violin_lightning.data.synthetic.smooth import smooth, spline_noise
from violin_lightning.data.synthetic.style import PerformerStyle

#: Rise and fall of the chest with each breath (m).
BREATH_M = 0.003
#: The joints the torso carries: (name, weight of the torso's turn and lean, weight of the breath).
TORSO_JOINTS = (
    ("spine1", 0.3, 0.0), ("spine2", 0.65, 0.5), ("spine3", 1.0, 1.0), ("neck", 1.0, 1.0), ("l_clavicle", 1.0, 1.0),
    ("r_clavicle", 1.0, 1.0), ("l_shoulder", 1.0, 1.0), ("r_shoulder", 1.0, 1.0),
)  # fmt: skip
#: How much of the torso's turn and lean the hips follow.
HIP_WEIGHT = 0.15


def rest_body(scale: float) -> dict[str, np.ndarray]:
    """The body's rest joints (:data:`~violin_lightning.data.synthetic.rest.BODY_REST`) scaled by a
    performer's height."""
    return {k: np.array(p) * scale for k, p in rest.BODY_REST.items()}


@dataclass
class Torso:
    """The torso's motion per frame: a turn (``yaw``) and a lean (``lean_x``, ``lean_y``) about the
    rest pelvis ``pelvis0``, the pelvis moved to ``pelvis [F, 3]``, and the breath's rise ``breath``
    (m). ``R [F, 3, 3]`` is the whole turn and lean."""

    yaw: np.ndarray
    lean_x: np.ndarray
    lean_y: np.ndarray
    pelvis0: np.ndarray
    pelvis: np.ndarray
    breath: np.ndarray
    R: np.ndarray
    _turns: dict = field(default_factory=dict, repr=False)

    def carry(self, p: np.ndarray, weight: float, lift_w: float) -> np.ndarray:
        """Rest point ``p [3]`` carried by ``weight`` of the turn and lean and ``lift_w`` of the breath
        -> ``[F, 3]``."""
        if weight not in self._turns:
            self._turns[weight] = (
                geometry.rotation_z(weight * self.yaw)
                @ geometry.rotation_y(weight * self.lean_x)
                @ geometry.rotation_x(weight * self.lean_y)
            )
        q = np.einsum("fij,j->fi", self._turns[weight], p - self.pelvis0) + self.pelvis
        q[:, 2] += lift_w * self.breath
        return q


def torso_motion(body: dict, style: PerformerStyle, t: np.ndarray, a: np.ndarray, rng) -> Torso:
    """The torso of performer ``style`` over times ``t``: slow spline noise turns, leans and shifts it,
    it turns a little with the bow (contact coordinate ``a``), and it breathes."""
    pelvis0 = body["pelvis"]
    noise = spline_noise(rng, t, 0.3, 1.0, 8)
    yaw = np.deg2rad(style.body_sway_deg) * noise[:, 0] + np.deg2rad(1.0) * (a / ins.HAIR_LENGTH - 0.5)
    lean_x = np.deg2rad(0.5 * style.body_sway_deg) * noise[:, 1]
    lean_y = np.deg2rad(0.5 * style.body_sway_deg) * noise[:, 2]
    shift = np.stack([0.012 * noise[:, 3], 0.006 * noise[:, 4], np.zeros(len(t))], -1)
    breath = BREATH_M * np.sin(2 * np.pi * style.breath_rate_hz * t + rng.uniform(0, 2 * np.pi))
    R_t = geometry.rotation_z(yaw) @ geometry.rotation_y(lean_x) @ geometry.rotation_x(lean_y)
    return Torso(yaw, lean_x, lean_y, pelvis0, pelvis0 + shift, breath, R_t)


def body_joints(torso: Torso, body: dict, scale: float) -> np.ndarray:
    """Joints ``[F, 73, 3]``: the pelvis, spine, clavicles and shoulders carried by ``torso``, the hips
    following a little, the feet planted at rest and the knees (thigh and shin scaled by ``scale``)
    between them; every other joint is zero."""
    joints = np.zeros((len(torso.pelvis), sk.J, 3))
    J = sk.JOINT_INDEX
    joints[:, J["pelvis"]] = torso.pelvis
    for name, w, lw in TORSO_JOINTS:
        joints[:, J[name]] = torso.carry(body[name], w, lw)
    for side in ("l", "r"):
        hip = torso.carry(body[f"{side}_hip"], HIP_WEIGHT, 0.0)
        joints[:, J[f"{side}_hip"]] = hip
        for part in ("ankle", "heel", "toe"):
            joints[:, J[f"{side}_{part}"]] = body[f"{side}_{part}"]
        joints[:, J[f"{side}_knee"]] = two_link_elbow(
            hip, joints[:, J[f"{side}_ankle"]], rest.KNEE_POLE, rest.THIGH * scale, rest.SHIN * scale
        )
    return joints


def violin_rest_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The violin's rotation ``[3, 3]`` in the rest posture: the scroll ``yaw_deg`` left of forward and
    ``pitch_deg`` above horizontal, the top plate rolled ``roll_deg`` toward the bow (rolling about +x
    moves the plate normal z toward -y, the E side)."""
    yaw0, pitch0, roll0 = np.deg2rad([yaw_deg, pitch_deg, roll_deg])
    scroll = np.array([-np.sin(yaw0) * np.cos(pitch0), np.cos(yaw0) * np.cos(pitch0), np.sin(pitch0)])
    return geometry.frame_from_axes(scroll, np.array([0.0, 0.0, 1.0])) @ geometry.rotation_x(roll0)


def violin_pose(
    torso: Torso, scale: float, style: PerformerStyle, t: np.ndarray, fps: int, loud, psi, rng
) -> tuple[np.ndarray, np.ndarray]:
    """The violin's world pose ``[F, 4, 3]`` and its sway angles ``[F, 3]`` (radians): rigid with the
    chest, plus sway about the collarbone rest, a swell with the loudness ``loud`` and a counter-roll
    toward the bow's inclination ``psi``."""
    Rv0 = violin_rest_rotation(style.violin_yaw_deg, style.violin_pitch_deg, style.violin_roll_deg)
    sw = spline_noise(rng, t, style.sway_rate_hz, np.deg2rad(style.sway_deg), 3)
    loud_s = np.log1p(loud) / np.log1p(40.0)
    swell = np.deg2rad(1.5) * smooth(loud_s, fps, 0.6)
    counter = -0.08 * (psi - np.deg2rad(0.0))
    R_sway = (
        geometry.rotation_z(sw[:, 0])
        @ geometry.rotation_y(-(sw[:, 1] + swell))
        @ geometry.rotation_x(sw[:, 2] + counter)
    )
    Rv = torso.R @ Rv0 @ R_sway
    pivot = torso.carry(rest.VIOLIN_REST_WORLD * scale, 1.0, 1.0) + 0.01 * style.sway_cm * spline_noise(
        rng, t, style.sway_rate_hz, 1.0, 3
    )
    tv = pivot - np.einsum("fij,j->fi", Rv, rest.VIOLIN_REST_LOCAL)
    return geometry.make_pose(Rv, tv), sw


def place_head(joints: np.ndarray, violin: np.ndarray, torso_R: np.ndarray, sway_yaw: np.ndarray) -> None:
    """The head (in ``joints``, in place) on the chinrest of ``violin``, turned with the torso
    ``torso_R`` and half the violin's sway ``sway_yaw``; the neck does not stretch: the head sits toward
    the chinrest at the take's one neck length."""
    J = sk.JOINT_INDEX
    chin = geometry.points_to_world(rest.CHINREST_LOCAL[None], violin)[:, 0]
    R_h = torso_R @ geometry.rotation_z(0.5 * sway_yaw)
    head = chin + np.einsum("fij,j->fi", R_h, rest.HEAD_FROM_CHIN)
    to_head = head - joints[:, J["neck"]]
    length = np.linalg.norm(to_head, axis=-1, keepdims=True)
    joints[:, J["head"]] = joints[:, J["neck"]] + np.median(length) * to_head / length
    joints[:, J["head_top"]] = joints[:, J["head"]] + np.einsum(
        "fij,j->fi", R_h, rest.HEAD_TOP_LENGTH * rest.HEAD_TOP_DIR
    )


def place_hands(
    joints: np.ndarray, violin: np.ndarray, bow_v: np.ndarray, tips: np.ndarray, hb: np.ndarray, a: np.ndarray
) -> np.ndarray:
    """Both hands (in ``joints``, in place): the left hand around the fingertips ``tips`` at hand base
    ``hb`` in the violin frame, the right hand on the frog of the bow ``bow_v`` (violin frame) at
    contact coordinate ``a``. Returns the bow's world pose ``[F, 4, 3]``."""
    J = sk.JOINT_INDEX
    left = left_hand(tips, hb)
    names = list(left)
    pts = geometry.points_to_world(np.stack([left[n] for n in names], 1), violin)
    for k, n in enumerate(names):
        joints[:, J[f"l_{n}"]] = pts[:, k]
    bow_w = geometry.pose_to_world(bow_v, violin)
    right = right_hand(a)
    names = list(right)
    pts = geometry.points_to_world(np.stack([right[n] for n in names], 1), bow_w)
    for k, n in enumerate(names):
        joints[:, J[f"r_{n}"]] = pts[:, k]
    return bow_w


def place_arms(
    joints: np.ndarray, torso_R: np.ndarray, psi: np.ndarray, scale: float, elbow_raise: float
) -> None:
    """The elbows (in ``joints``, in place) between the shoulders and the wrists: the left under the
    instrument, the right raised by ``elbow_raise`` with the bow's inclination ``psi``; the right
    shoulder protracts (turns forward about the clavicle) when the bow hand reaches far."""
    J = sk.JOINT_INDEX
    up = np.array([0.0, 0.0, 1.0])
    l_pole = np.einsum("fij,j->fi", torso_R, rest.L_ELBOW_POLE)
    r_pole = (
        np.einsum("fij,j->fi", torso_R, rest.R_ELBOW_POLE) + (elbow_raise * 1.6 * np.sin(psi))[:, None] * up
    )
    cl, sh = joints[:, J["r_clavicle"]], joints[:, J["r_shoulder"]]
    arm = (rest.UPPER_ARM + rest.FOREARM) * scale
    want = reach(sh, joints[:, J["r_wrist"]], arm, start=0.78, width=0.10)
    bone = np.linalg.norm(sh - cl, axis=-1, keepdims=True)
    joints[:, J["r_shoulder"]] = cl + bone * (want - cl) / np.linalg.norm(want - cl, axis=-1, keepdims=True)
    for side, pole in (("l", l_pole), ("r", r_pole)):
        joints[:, J[f"{side}_elbow"]] = two_link_elbow(
            joints[:, J[f"{side}_shoulder"]],
            joints[:, J[f"{side}_wrist"]],
            pole,
            rest.UPPER_ARM * scale,
            rest.FOREARM * scale,
        )
