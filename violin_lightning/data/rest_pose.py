"""A hand-built take of a standing violinist holding the violin and bow: a fixture for tests and
the documentation figure. It is not a performance of the synthetic violinist (:mod:`.synthetic`),
but it stands in the same rest posture (:mod:`.synthetic.rest`, the one home of every rest
constant) and its body, head, hands and arms are placed by the synthetic violinist's own steps
(:mod:`.synthetic.body`).

World frame (metres): z up, the performer faces +y, x points to the performer's right, the
floor is z = 0 and the pelvis stands 1 m above it. This is the frame that
:func:`violin_lightning.geometry.anchor_to_world` puts generated motion in (pelvis at the
origin), shifted up by the pelvis height.

Posture (the performer's height scale is 1):

* The violin lies on the left collarbone under the jaw, the scroll 40° left of forward and 15°
  above horizontal, rolled 25° toward the bow side (the top plate faces up and to the right).
* The bow crosses the A string 30 mm from the bridge at the middle of the hair, inclined for the
  A string, its frog on the E side in the right hand; it makes one slow down-bow over the take
  (10 cm of hair, from 27.5 to 37.5 cm from the frog, eased in and out).
* The left hand is in first position: the four fingertips hover 8 mm above the A string over
  the stops of B4, C#5, D5 and E5, the hand shaped around them as the synthetic violinist shapes
  it; the elbow is under the instrument.
* The right hand holds the frog as the synthetic violinist holds it.
* A little smooth motion: the upper body turns ±1.5° about the vertical and breathes, the hips
  follow a little, the feet stay planted and the knees follow the hips.

Audio is a quiet 440 Hz sine; the MIDI is one A4 note (the open A string) spanning the take.
"""

from __future__ import annotations

import numpy as np
import pretty_midi

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning.data.synthetic import rest
from violin_lightning.data.synthetic.body import (
    BREATH_M,
    Torso,
    body_joints,
    place_arms,
    place_hands,
    place_head,
    rest_body,
    violin_rest_rotation,
)
from violin_lightning.data.take import Take

#: The violin's posture (degrees): scroll left of forward, scroll above horizontal, top plate rolled
#: toward the bow side.
VIOLIN_YAW_DEG, VIOLIN_PITCH_DEG, VIOLIN_ROLL_DEG = 40.0, 15.0, 25.0
#: Bow: string (A), bow-bridge distance, contact coordinate along the hair, half the stroke, stick
#: tilt toward the scroll (the inclination is the A string's, ``instrument.STRING_INCLINATION_DEG``).
BOW_STRING = 2
BOW_BETA = 0.030
BOW_CONTACT = 0.5 * ins.HAIR_LENGTH
BOW_STROKE = 0.05
BOW_TILT_DEG = 12.0
#: The left fingertips hover this high above the A string (violin z, m) over these stops (semitones).
HOVER_M = 0.008
STOPS = {"index": 2, "middle": 4, "ring": 5, "little": 7}
#: The upper body's turn (degrees, Hz) and the breath's rate (Hz).
SWAY_DEG, SWAY_HZ, BREATH_HZ = 1.5, 0.4, 0.25
#: The right elbow's rise over the strings (the middle of the synthetic performers' range).
ELBOW_RAISE = 1.0


def violin_in_world() -> np.ndarray:
    """The violin's rotation ``[3, 3]`` at rest (columns: violin x, y, z in the world)."""
    return violin_rest_rotation(VIOLIN_YAW_DEG, VIOLIN_PITCH_DEG, VIOLIN_ROLL_DEG)


def bow_in_violin(contact: float | np.ndarray = BOW_CONTACT) -> np.ndarray:
    """The bow pose ``[..., 4, 3]`` in the violin frame with the A string touching the hair at
    ``contact`` metres from the frog (scalar or array), built with :func:`instrument.bow_pose`: the
    A string's inclination, ``BOW_BETA`` from the bridge, the stick tilted toward the scroll. The
    hair runs from the frog (E side, in the right hand) toward the G side (+y)."""
    contact = np.asarray(contact, dtype=np.float64)
    C = ins.contact_point(BOW_STRING, BOW_BETA)
    psi = np.deg2rad(ins.STRING_INCLINATION_DEG[BOW_STRING])
    return ins.bow_pose(
        np.broadcast_to(C, (*contact.shape, 3)),
        np.full(contact.shape, psi),
        contact,
        tilt=np.full(contact.shape, np.deg2rad(BOW_TILT_DEG)),
    )


def _torso(t: np.ndarray, body: dict) -> Torso:
    """The fixture's torso: a sinusoidal turn about the vertical through the pelvis, no lean, the
    pelvis still, and breathing."""
    yaw = np.deg2rad(SWAY_DEG) * np.sin(2 * np.pi * SWAY_HZ * t)
    still = np.zeros_like(t)
    pelvis = np.broadcast_to(body["pelvis"], (len(t), 3)).copy()
    breath = BREATH_M * np.sin(2 * np.pi * BREATH_HZ * t)
    return Torso(yaw, still, still, body["pelvis"], pelvis, breath, geometry.rotation_z(yaw))


def rest_pose_arrays(n_frames: int = 60, fps: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(joints [F,73,3], bow [F,4,3], violin [F,4,3])`` float64 in the world (see module doc)."""
    t = np.arange(n_frames) / fps
    T = max(n_frames / fps, 1e-9)
    body = rest_body(1.0)
    torso = _torso(t, body)
    joints = body_joints(torso, body, 1.0)
    # The violin: rigid with the chest, resting on the collarbone.
    Rv = torso.R @ violin_in_world()
    pivot = torso.carry(rest.VIOLIN_REST_WORLD, 1.0, 1.0)
    violin = geometry.make_pose(Rv, pivot - np.einsum("fij,j->fi", Rv, rest.VIOLIN_REST_LOCAL))
    place_head(joints, violin, torso.R, np.zeros_like(t))
    # One slow down-bow about the middle of the hair, at rest at both ends (a raised-cosine ease),
    # so the motion plays exactly one note, like the MIDI.
    contact = BOW_CONTACT - BOW_STROKE * np.cos(np.pi * t / T)
    tips = np.stack([ins.stop_point(BOW_STRING, n) + np.array([0.0, 0.0, HOVER_M]) for n in STOPS.values()])
    tips = np.broadcast_to(tips, (n_frames, 4, 3))
    bow = place_hands(
        joints, violin, bow_in_violin(contact), tips, np.full(n_frames, rest.L_BASE_REF), contact
    )
    psi = np.full(n_frames, np.deg2rad(ins.STRING_INCLINATION_DEG[BOW_STRING]))
    place_arms(joints, torso.R, psi, 1.0, ELBOW_RAISE)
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
