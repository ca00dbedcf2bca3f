"""The skeleton: joint names, parents, groups and the row layout of the model tensor.

This module is the single source of truth for the data contract (see ``docs/design.md``):

* ``J = 73`` joints per frame, in metres: 25 body joints, then 24 left-hand joints, then
  24 right-hand joints.
* The model tensor ``x0`` has ``J + 4 = 77`` rows of 3 coordinates in the violin-local
  frame: the 73 joints, then the bow's 4×3 pose (rows 73..75 are the rotation ``R``, row 76 is
  the translation ``t``; see :mod:`violin_lightning.geometry` for the pose convention).
"""

from __future__ import annotations

BODY_JOINTS: tuple[str, ...] = (
    "pelvis", "spine1", "spine2", "spine3", "neck", "head", "head_top",
    "l_hip", "l_knee", "l_ankle", "l_heel", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_heel", "r_toe",
    "l_clavicle", "l_shoulder", "l_elbow", "l_wrist",
    "r_clavicle", "r_shoulder", "r_elbow", "r_wrist",
)  # fmt: skip

BODY_PARENTS: dict[str, str | None] = {
    "pelvis": None, "spine1": "pelvis", "spine2": "spine1", "spine3": "spine2",
    "neck": "spine3", "head": "neck", "head_top": "head",
    "l_hip": "pelvis", "l_knee": "l_hip", "l_ankle": "l_knee", "l_heel": "l_ankle", "l_toe": "l_ankle",
    "r_hip": "pelvis", "r_knee": "r_hip", "r_ankle": "r_knee", "r_heel": "r_ankle", "r_toe": "r_ankle",
    "l_clavicle": "spine3", "l_shoulder": "l_clavicle", "l_elbow": "l_shoulder", "l_wrist": "l_elbow",
    "r_clavicle": "spine3", "r_shoulder": "r_clavicle", "r_elbow": "r_shoulder", "r_wrist": "r_elbow",
}  # fmt: skip

FINGERS: tuple[str, ...] = ("index", "middle", "ring", "little")
FINGER_JOINTS: tuple[str, ...] = ("mcp", "pip", "dip", "tip")
THUMB_JOINTS: tuple[str, ...] = ("cmc", "mcp", "ip", "tip")
PALM_MARKERS: tuple[str, ...] = ("palm_index_base", "palm_little_base", "palm_centre", "hand_back")


def _hand_local_names() -> tuple[str, ...]:
    names = [f"thumb_{j}" for j in THUMB_JOINTS]
    for f in FINGERS:
        names += [f"{f}_{j}" for j in FINGER_JOINTS]
    names += list(PALM_MARKERS)
    return tuple(names)


HAND_LOCAL: tuple[str, ...] = _hand_local_names()  # 24 names without side prefix


def _hand_local_parent(name: str) -> str:
    """Parent of a hand-local joint; ``"wrist"`` means the hand's wrist body joint."""
    if name in PALM_MARKERS:
        return "wrist"
    digit, part = name.rsplit("_", 1)
    chain = THUMB_JOINTS if digit == "thumb" else FINGER_JOINTS
    i = chain.index(part)
    return "wrist" if i == 0 else f"{digit}_{chain[i - 1]}"


LEFT_HAND: tuple[str, ...] = tuple(f"l_{n}" for n in HAND_LOCAL)
RIGHT_HAND: tuple[str, ...] = tuple(f"r_{n}" for n in HAND_LOCAL)
JOINTS: tuple[str, ...] = BODY_JOINTS + LEFT_HAND + RIGHT_HAND

N_BODY = len(BODY_JOINTS)
N_HAND = len(HAND_LOCAL)
J = len(JOINTS)
BOW_ROWS = 4
N_ROWS = J + BOW_ROWS  # rows of the model tensor
assert (N_BODY, N_HAND, J, N_ROWS) == (25, 24, 73, 77)

JOINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(JOINTS)}


def _parents() -> dict[str, str | None]:
    parents = dict(BODY_PARENTS)
    for side in ("l", "r"):
        for n in HAND_LOCAL:
            p = _hand_local_parent(n)
            parents[f"{side}_{n}"] = f"{side}_wrist" if p == "wrist" else f"{side}_{p}"
    return parents


PARENTS: dict[str, str | None] = _parents()
#: ``PARENT_INDEX[i]`` is the row of joint ``i``'s parent, ``-1`` for the root (pelvis).
PARENT_INDEX: tuple[int, ...] = tuple(-1 if PARENTS[n] is None else JOINT_INDEX[PARENTS[n]] for n in JOINTS)

#: Bones drawn and exported: ``(parent, child)`` row pairs.
BONES: tuple[tuple[int, int], ...] = tuple((p, c) for c, p in enumerate(PARENT_INDEX) if p >= 0)


def idx(*names: str) -> list[int]:
    """Row indices of the named joints."""
    return [JOINT_INDEX[n] for n in names]


# --- rows of the model tensor -------------------------------------------------------------
JOINT_ROWS: tuple[int, ...] = tuple(range(J))
BOW_R_ROWS: tuple[int, ...] = (J, J + 1, J + 2)  # rotation R (P[:3])
BOW_T_ROW: int = J + 3  # translation t (P[3])
BOW_POSE_ROWS: tuple[int, ...] = (J, J + 1, J + 2, J + 3)

LEFT_HAND_ROWS: tuple[int, ...] = tuple(JOINT_INDEX[n] for n in LEFT_HAND)
RIGHT_HAND_ROWS: tuple[int, ...] = tuple(JOINT_INDEX[n] for n in RIGHT_HAND)
HAND_ROWS: tuple[int, ...] = LEFT_HAND_ROWS + RIGHT_HAND_ROWS
ARM_ROWS: tuple[int, ...] = tuple(idx("l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist"))
BODY_ROWS: tuple[int, ...] = tuple(range(N_BODY))

#: A's input: both hands (48), the arm joints (6) and the bow's 4 rows -> 58 rows.
A_INPUT_ROWS: tuple[int, ...] = HAND_ROWS + ARM_ROWS + BOW_POSE_ROWS

#: Groups for per-group metrics (rows of the model tensor).
GROUPS: dict[str, tuple[int, ...]] = {
    "all": tuple(range(N_ROWS)),
    "joints": JOINT_ROWS,
    "body": BODY_ROWS,
    "right_arm": tuple(idx("r_clavicle", "r_shoulder", "r_elbow", "r_wrist")) + RIGHT_HAND_ROWS,
    "left_arm": tuple(idx("l_clavicle", "l_shoulder", "l_elbow", "l_wrist")),
    "left_hand": LEFT_HAND_ROWS,
    "right_hand": RIGHT_HAND_ROWS,
    "bow": BOW_POSE_ROWS,
}

FINGERTIPS_LEFT: tuple[int, ...] = tuple(idx(*(f"l_{f}_tip" for f in FINGERS)))


def layout() -> dict:
    """A description of the layout, stored in checkpoints and compared on load."""
    return {"joints": list(JOINTS), "n_rows": N_ROWS, "a_input_rows": list(A_INPUT_ROWS)}
