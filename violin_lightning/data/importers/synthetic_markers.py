"""The synthetic violinist as a marker recording: a take's joints and instrument poses turned into
the skin markers of the shipped marker set (``conf/import/vl_fullbody_hands.yaml``), with optional
noise and occlusion, written as C3D and/or TRC next to the take's audio and MIDI.

This gives the importer a ground truth (the take itself) and users an example recording.

**Where the markers sit.** Each marker is fixed in a segment frame computed from the take's
joints, at a skin offset from the joint it belongs to (offsets do not scale with the performer's
size: they are soft tissue and marker radius):

* pairs on opposite sides of a joint (epicondyles of knees and elbows, malleoli, wrist styloids,
  front and back of the spine joints, the four head-band markers): the joint is their mean;
* single markers on bony landmarks at an offset from a joint centre inside the body (ASIS, PSIS
  and sacrum for the hips and pelvis, acromion for the shoulder, C7 for the neck, the clavicle
  heads, heel and toe): the map gives the offset in a frame built from markers;
* one marker on the back of every finger and thumb joint, ``DIGIT_DEPTH`` from the joint centre
  along the digit's curl radius (the digit's joints lie on an arc, so these markers lie on a
  concentric one);
* five on the violin and four on the bow (one on a 45 mm rod at the frog, off the stick's axis,
  so that the roll about the stick is observable), rigid in the frames of ``instrument.py``.

**Noise and occlusion** (:func:`degrade`): white Gaussian noise whose 3-D RMS is ``noise_mm`` (the way
mocap systems quote their marker error; ``noise_mm / sqrt(3)`` per coordinate), and
gaps on a seeded ``occluded_fraction`` of the markers: each has one run of ``gap_frames`` (uniform)
frames at a random time and further runs at a rate of ``gap_rate_hz``, written as missing points.

:func:`write_recording` writes ``<name>.c3d`` / ``<name>.trc`` (markers, mm, z up), ``<name>.wav``,
``<name>.mid``, ``<name>.json`` (performer, piece) and ``<name>_static.c3d`` (a two-second static
trial with the instruments' calibration landmarks), all atomically.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import soundfile as sf

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.importers import markers as mk
from violin_lightning.data.importers.marker_map import FrameSpec, fit_circles, frame_rotation
from violin_lightning.data.take import Take

#: Depth of a digit marker's centre above its joint centre (skin, marker base and radius), m.
DIGIT_DEPTH = {"thumb": 0.0085, "index": 0.0075, "middle": 0.0075, "ring": 0.0075, "little": 0.007}
DIGIT_CODES = {"thumb": "TH", "index": "IN", "middle": "MI", "ring": "RI", "little": "LI"}

#: Violin markers (violin frame, m): scroll, upper bout (G and E side), lower bout (E side), end button.
VIOLIN_TEMPLATE: dict[str, tuple[float, float, float]] = {
    "VSCR": (0.392, 0.0, -0.012),
    "VUBG": (0.110, 0.086, -0.030),
    "VUBE": (0.110, -0.086, -0.030),
    "VLBE": (-0.080, -0.103, -0.030),
    "VEND": (-0.168, 0.0, -0.048),
}
#: Calibration landmarks of a static trial (violin frame): the bridge-top centre (the origin), the
#: nut's centre, the G and E ends of the bridge top and the end button's tip.
VIOLIN_LANDMARKS: dict[str, tuple[float, float, float]] = {
    "VCBR": (0.0, 0.0, 0.0),
    "VCNT": (0.328, 0.0, -0.020),
    "VCBG": (0.0, 0.01725, -0.0015),
    "VCBE": (0.0, -0.01725, -0.0015),
}
#: Bow markers (bow frame, m): the end of the screw button behind the frog, the stick's middle, the
#: stick near the tip, and one on a 45 mm rod under the frog's outer face, off the stick's axis so
#: that the roll about the stick is observable.
BOW_TEMPLATE: dict[str, tuple[float, float, float]] = {
    "BBUT": (-0.045, 0.0, 0.018),
    "BSTM": (0.300, 0.0, 0.019),
    "BSTT": (0.660, 0.0, 0.014),
    "BFRG": (0.012, -0.032, -0.032),
}
#: Calibration landmarks (bow frame): the hair at the frog (the origin), the hair at the tip and
#: the stick over the frog.
BOW_LANDMARKS: dict[str, tuple[float, float, float]] = {
    "BCHF": (0.0, 0.0, 0.0),
    "BCHT": (0.65, 0.0, 0.0),
    "BCSF": (0.0, 0.0, 0.018),
}

# Single markers: label -> (joint, segment frame, offset of the marker from the joint in that frame).
# Frames (computed from the joints, see _segment_frames): x to the performer's right, y forward,
# z up for pelvis, thorax, feet; the head's z is up through the head top; a hand's x points from the
# wrist to the back of the hand and its z out of the back of the hand.
_SINGLE: dict[str, tuple[str, str, tuple[float, float, float]]] = {
    "LASI": ("l_hip", "pelvis", (-0.034, 0.046, 0.072)),
    "RASI": ("r_hip", "pelvis", (0.034, 0.046, 0.072)),
    "LPSI": ("l_hip", "pelvis", (0.045, -0.110, 0.072)),
    "RPSI": ("r_hip", "pelvis", (-0.045, -0.110, 0.072)),
    "SACR": ("pelvis", "pelvis", (0.0, -0.115, 0.020)),
    "C7": ("neck", "thorax", (0.0, -0.065, 0.0)),
    "CLAV": ("neck", "thorax", (0.0, 0.065, -0.045)),
    "LCLV": ("l_clavicle", "thorax", (-0.010, 0.012, 0.010)),
    "RCLV": ("r_clavicle", "thorax", (0.010, 0.012, 0.010)),
    "LSHO": ("l_shoulder", "thorax", (0.0, 0.0, 0.045)),
    "RSHO": ("r_shoulder", "thorax", (0.0, 0.0, 0.045)),
    "LHEE": ("l_heel", "l_foot", (0.0, -0.012, 0.010)),
    "RHEE": ("r_heel", "r_foot", (0.0, -0.012, 0.010)),
    "LTOE": ("l_toe", "l_foot", (0.0, 0.0, 0.010)),
    "RTOE": ("r_toe", "r_foot", (0.0, 0.0, 0.010)),
    "LHB": ("l_hand_back", "l_hand", (0.0, 0.0, 0.0)),
    "RHB": ("r_hand_back", "r_hand", (0.0, 0.0, 0.0)),
}
# Pairs: (label at +d, label at -d, joint, axis, d): the joint is the pair's mean.
_PAIRS: tuple[tuple[str, str, str, str, float], ...] = (
    ("L3", "ABD", "spine1", "pelvis_back", 0.090),
    ("T12", "XIPH", "spine2", "thorax_back", 0.095),
    ("T6", "STRN", "spine3", "thorax_back", 0.100),
    ("LKNE", "LKNM", "l_knee", "l_knee_lateral", 0.050),
    ("RKNE", "RKNM", "r_knee", "r_knee_lateral", 0.050),
    ("LANK", "LMED", "l_ankle", "l_foot_left", 0.035),
    ("RANK", "RMED", "r_ankle", "r_foot_right", 0.035),
    ("LELB", "LELM", "l_elbow", "l_elbow_lateral", 0.035),
    ("RELB", "RELM", "r_elbow", "r_elbow_lateral", 0.035),
    ("LWRA", "LWRB", "l_wrist", "l_radial", 0.025),
    ("RWRA", "RWRB", "r_wrist", "r_radial", 0.025),
)
_HEAD = {"LFHD": (-0.070, 0.085), "RFHD": (0.070, 0.085), "LBHD": (-0.070, -0.085), "RBHD": (0.070, -0.085)}


def _digit_joints(side: str, digit: str) -> list[str]:
    parts = sk.THUMB_JOINTS if digit == "thumb" else sk.FINGER_JOINTS
    return [f"{side}_{digit}_{p}" for p in parts]


def digit_labels(side: str, digit: str) -> list[str]:
    """``["LIN1", "LIN2", "LIN3", "LIN4"]`` for the left index: one per joint, base to tip."""
    return [f"{side.upper()}{DIGIT_CODES[digit]}{k}" for k in range(1, 5)]


def marker_labels() -> list[str]:
    """Every marker of the set, in file order (body, hands, violin, bow)."""
    out = list(_HEAD) + [p[0] for p in _PAIRS[:3]] + [p[1] for p in _PAIRS[:3]]
    out += [lab for lab in _SINGLE if not lab.endswith("HB")]
    out += [x for p in _PAIRS[3:] for x in p[:2]]
    for side in ("l", "r"):
        out.append(f"{side.upper()}HB")
        for digit in ("thumb", *sk.FINGERS):
            out += digit_labels(side, digit)
    out += list(VIOLIN_TEMPLATE) + list(BOW_TEMPLATE)
    return out


def _joint_dict(joints: np.ndarray) -> dict[str, np.ndarray]:
    return {n: joints[:, i].astype(np.float64) for i, n in enumerate(sk.JOINTS)}


def _segment_frames(J: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Rotations ``[F,3,3]`` of the segments, from the joints alone."""
    F = len(J["pelvis"])
    pts = dict(J)
    for side in ("l", "r"):
        pts[f"{side}_heel_up"] = J[f"{side}_heel"] + np.array([0.0, 0.0, 1.0])
    specs = {
        "pelvis": FrameSpec("pelvis", ("pelvis",), ("x", ("l_hip",), ("r_hip",)), ("z", ("pelvis",), ("spine1",))),
        "thorax": FrameSpec(
            "thorax", ("spine3",), ("x", ("l_clavicle",), ("r_clavicle",)), ("z", ("spine3",), ("neck",))
        ),
        "head": FrameSpec("head", ("head",), ("z", ("head",), ("head_top",)), ("x", ("l_clavicle",), ("r_clavicle",))),
    }
    for side in ("l", "r"):
        specs[f"{side}_foot"] = FrameSpec(
            f"{side}_foot", (f"{side}_heel",), ("y", (f"{side}_heel",), (f"{side}_toe",)),
            ("z", (f"{side}_heel",), (f"{side}_heel_up",)),
        )  # fmt: skip
        # y: toward the ulnar side on the left hand, the radial side on the right, so z is dorsal.
        a, b = (f"{side}_index_mcp", f"{side}_little_mcp") if side == "l" else (f"{side}_little_mcp",
                f"{side}_index_mcp")
        specs[f"{side}_hand"] = FrameSpec(
            f"{side}_hand", (f"{side}_hand_back",), ("x", (f"{side}_wrist",), (f"{side}_hand_back",)), ("y", (a,), (b,))
        )
    out = {k: frame_rotation(pts, s)[0] for k, s in specs.items()}
    assert all(v.shape == (F, 3, 3) for v in out.values())
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _axes(J: dict[str, np.ndarray], R: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Unit directions ``[F,3]`` along which the pairs straddle their joints."""
    out = {
        "pelvis_back": -R["pelvis"][..., 1],
        "thorax_back": -R["thorax"][..., 1],
        "l_foot_left": -R["l_foot"][..., 0],
        "r_foot_right": R["r_foot"][..., 0],
        "l_radial": -R["l_hand"][..., 1],
        "r_radial": R["r_hand"][..., 1],
    }
    for side, sgn in (("l", -1.0), ("r", 1.0)):
        thigh = J[f"{side}_knee"] - J[f"{side}_hip"]
        lat = sgn * R["pelvis"][..., 0]
        out[f"{side}_knee_lateral"] = _unit(lat - (lat * _unit(thigh)).sum(-1, keepdims=True) * _unit(thigh))
        upper = _unit(J[f"{side}_elbow"] - J[f"{side}_shoulder"])
        up = R["thorax"][..., 2]
        out[f"{side}_elbow_lateral"] = _unit(np.cross(upper, up)) * (-sgn)
    return out


def marker_positions(take: Take) -> tuple[list[str], np.ndarray]:
    """``(labels, points [F, M, 3])``: the clean markers of ``take`` (metres, world), no noise."""
    J = _joint_dict(take.joints)
    R = _segment_frames(J)
    ax = _axes(J, R)
    pos: dict[str, np.ndarray] = {}
    for lab, (joint, frame, off) in _SINGLE.items():
        pos[lab] = J[joint] + R[frame] @ np.asarray(off)
    for plus, minus, joint, axis, d in _PAIRS:
        pos[plus] = J[joint] + d * ax[axis]
        pos[minus] = J[joint] - d * ax[axis]
    for lab, (x, y) in _HEAD.items():
        pos[lab] = J["head"] + R["head"] @ np.array([x, y, 0.0])
    for side in ("l", "r"):
        dorsal = R[f"{side}_hand"][..., 2]
        for digit in ("thumb", *sk.FINGERS):
            names = _digit_joints(side, digit)
            P = np.stack([J[n] for n in names], 1)
            C, _ = fit_circles(P, dorsal)
            for lab, k in zip(digit_labels(side, digit), range(4)):
                pos[lab] = P[:, k] + DIGIT_DEPTH[digit] * _unit(P[:, k] - C)
    for tpl, pose in ((VIOLIN_TEMPLATE, take.violin), (BOW_TEMPLATE, take.bow)):
        T = np.array(list(tpl.values()))
        W = geometry.points_to_world(np.broadcast_to(T, (len(pose), *T.shape)), np.asarray(pose, np.float64))
        for k, lab in enumerate(tpl):
            pos[lab] = W[:, k]
    labels = marker_labels()
    assert sorted(labels) == sorted(pos), set(labels) ^ set(pos)
    return labels, np.stack([pos[lab] for lab in labels], 1)


@dataclass
class Degradation:
    """What :func:`degrade` did: the noise and, per marker label, the missing runs ``[start, end)``."""

    noise_mm: float
    occluded: dict[str, list[tuple[int, int]]] = field(default_factory=dict)

    def missing_mask(self, labels: list[str], n_frames: int) -> np.ndarray:
        m = np.zeros((n_frames, len(labels)), bool)
        for lab, runs in self.occluded.items():
            k = labels.index(lab)
            for s, e in runs:
                m[s:e, k] = True
        return m


def degrade(
    labels: list[str],
    points: np.ndarray,
    noise_mm: float = 1.0,
    occluded_fraction: float = 0.1,
    gap_frames: tuple[int, int] = (5, 30),
    gap_rate_hz: float = 0.1,
    fps: float = 60.0,
    seed: int = 0,
) -> tuple[np.ndarray, Degradation]:
    """Noisy, occluded copy of ``points [F, M, 3]`` (see the module doc). Seeded."""
    rng = np.random.default_rng([int(seed), 0xC3D])
    F, M, _ = points.shape
    out = np.asarray(points, np.float64) + rng.normal(0.0, noise_mm * 1e-3 / np.sqrt(3.0), points.shape)
    deg = Degradation(noise_mm=float(noise_mm))
    n_occ = int(round(occluded_fraction * M))
    if n_occ and gap_rate_hz > 0:
        chosen = sorted(rng.choice(M, n_occ, replace=False).tolist())
        lo, hi = gap_frames
        for k in chosen:
            runs = []
            t = int(rng.integers(0, max(F - hi, 1)))  # every chosen marker has at least one gap
            while t < F:
                n = int(rng.integers(lo, hi + 1))
                e = min(t + n, F)
                runs.append((t, e))
                t = e + 1 + int(rng.exponential(fps / gap_rate_hz))
            for s, e in runs:
                out[s:e, k] = np.nan
            if runs:
                deg.occluded[labels[k]] = runs
    return out, deg


def static_trial(take: Take, seconds: float = 2.0, noise_mm: float = 1.0,
                 seed: int = 0) -> tuple[list[str], np.ndarray]:
    """A static trial: the instruments held still in the take's first pose, their tracking markers
    and calibration landmarks (``[F, M, 3]``, with noise)."""
    n = max(int(round(seconds * take.fps)), 2)
    rng = np.random.default_rng([int(seed), 0x57A])
    labels, cols = [], []
    for tpl, lm, pose in ((VIOLIN_TEMPLATE, VIOLIN_LANDMARKS, take.violin[0]),
                          (BOW_TEMPLATE, BOW_LANDMARKS, take.bow[0])):
        T = np.array([*tpl.values(), *lm.values()])
        W = geometry.points_to_world(T, np.asarray(pose, np.float64))
        labels += [*tpl, *lm]
        cols.append(W)
    P = np.concatenate(cols, 0)[None].repeat(n, 0)
    return labels, P + rng.normal(0.0, noise_mm * 1e-3 / np.sqrt(3.0), P.shape)


@dataclass
class Clocks:
    """The clocks of a synthetic recording (seconds). The audio file is the reference:
    ``t_audio = mocap_offset_s + (1 + mocap_drift) · t_mocap`` and likewise for the MIDI file.

    ``audio_lead_s`` / ``audio_tail_s`` of room tone surround the take in the audio file (the
    performer holds the first and last pose there); the mocap file starts at ``mocap_offset_s`` and
    runs to ``audio_tail_s / 2`` before the audio ends. ``timecode``: both files carry their start
    timecodes (C3D ``TIMECODE``, a Broadcast WAV ``bext`` chunk), as a timecode-synchronised studio
    writes them. ``clap``: a clapperboard with a marker on each arm (``CLAP``, ``CLAPB``) claps
    half a second before the take, in the audio too.
    """

    audio_lead_s: float = 0.0
    audio_tail_s: float = 0.0
    mocap_offset_s: float = 0.0
    mocap_drift: float = 0.0
    midi_offset_s: float = 0.0
    midi_drift: float = 0.0
    timecode: bool = True
    clap: bool = False
    audio_start_timecode_s: float = 36000.0  # 10:00:00:00

    def check(self) -> None:
        if self.midi_offset_s > self.audio_lead_s + LEAD_IN_FIRST_NOTE_S:
            raise ValueError(
                f"midi_offset_s {self.midi_offset_s} would put notes before the MIDI file's start: "
                f"raise audio_lead_s (now {self.audio_lead_s})"
            )
        if self.clap and self.audio_lead_s < 1.0:
            raise ValueError("a clap needs audio_lead_s >= 1")


#: The synthetic violinist's first note starts this late in a take (``synthetic.LEAD_IN_S``).
LEAD_IN_FIRST_NOTE_S = 0.3
CLAP_LABELS = ("CLAP", "CLAPB")
TIMECODE_RATE = 30.0


def _resample_markers(P: np.ndarray, fps: float, tau: np.ndarray) -> np.ndarray:
    """Markers ``P [F, M, 3]`` (take frames) at take times ``tau`` (s): cubic, the ends held."""
    from scipy.interpolate import CubicSpline

    t = np.arange(len(P)) / fps
    cs = CubicSpline(t, P.reshape(len(P), -1), axis=0)
    out = cs(np.clip(tau, 0.0, t[-1]))
    return out.reshape((len(tau),) + P.shape[1:])


def write_recording(
    take: Take,
    out_dir: os.PathLike | str,
    name: str | None = None,
    formats: tuple[str, ...] = ("c3d",),
    noise_mm: float = 1.0,
    occluded_fraction: float = 0.1,
    gap_frames: tuple[int, int] = (5, 30),
    gap_rate_hz: float = 0.1,
    seed: int = 0,
    static: bool = True,
    trc_up: str = "+y",
    clocks: Clocks | None = None,
) -> tuple[dict[str, Path], Degradation]:
    """Write ``take`` as a marker recording under ``out_dir`` (see the module doc).

    ``formats``: any of ``"c3d"``, ``"trc"`` (TRC is written with ``trc_up`` up, +y by default as
    OpenSim expects, and does not record it: import it with ``--up``). ``clocks`` plants offsets and
    drifts between audio, MIDI and mocap (default: none, with timecodes). Returns ``({kind: path},
    degradation)``; the degradation's missing runs are in the marker file's frames. Each file
    appears complete (written in a temporary folder, then moved).
    """
    for f in formats:
        if f not in ("c3d", "trc"):
            raise ValueError(f"unknown marker format {f!r} (c3d, trc)")
    ck = clocks or Clocks()
    ck.check()
    out_dir = Path(out_dir)
    name = name or take.name or "take"
    fps = float(take.fps)
    labels, clean = marker_positions(take)
    sr = int(take.sample_rate)
    rng = np.random.default_rng([int(seed), 0xA0D])
    # Audio: lead and tail of room tone around the take.
    room = lambda n: (1e-4 * rng.standard_normal(n)).astype(np.float32)  # noqa: E731
    lead, tail = int(round(ck.audio_lead_s * sr)), int(round(ck.audio_tail_s * sr))
    audio = np.concatenate([room(lead), np.asarray(take.audio, np.float32), room(tail)])
    if ck.audio_lead_s or ck.audio_tail_s or ck.mocap_offset_s or ck.mocap_drift or ck.clap:
        clean = _markers_on_mocap_clock(clean, fps, ck, len(audio) / sr)
    if ck.clap:
        labels, clean = _plant_clap(labels, clean, audio, fps, sr, ck, rng)
    pts, deg = degrade(labels, clean, noise_mm, occluded_fraction, gap_frames, gap_rate_hz, fps, seed)
    # MIDI on its own clock.
    midi = _midi_on_clock(take.midi, ck.audio_lead_s, ck.midi_offset_s, ck.midi_drift)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=out_dir))
    try:
        written = _write_recording_files(tmp, name, take, formats, labels, pts, fps, audio, sr, midi, ck, trc_up)
        if static:
            s_labels, s_pts = static_trial(take, noise_mm=noise_mm, seed=seed)
            written["static"] = mk.write_c3d(tmp / f"{name}_static.c3d", s_labels, s_pts, take.fps)
        final = {}
        for kind, p in written.items():
            dest = out_dir / p.name
            os.replace(p, dest)
            final[kind] = dest
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final, deg


def _markers_on_mocap_clock(clean: np.ndarray, fps: float, ck: Clocks, dur_audio: float) -> np.ndarray:
    """The markers resampled at the mocap's frames: frame ``k`` at audio time ``offset + (1 + drift)
    k / fps``, i.e. take time that minus the audio's lead; the mocap ends half the audio's tail
    before the audio does."""
    end_audio = dur_audio - 0.5 * ck.audio_tail_s
    n = int(np.floor((end_audio - ck.mocap_offset_s) / (1 + ck.mocap_drift) * fps))
    t_audio = ck.mocap_offset_s + (1 + ck.mocap_drift) * np.arange(n) / fps
    return _resample_markers(clean, fps, t_audio - ck.audio_lead_s)


def _plant_clap(
    labels: list[str], clean: np.ndarray, audio: np.ndarray, fps: float, sr: int, ck: Clocks, rng: np.random.Generator
) -> tuple[list[str], np.ndarray]:
    """A clapperboard half a second before the take: its two markers (:data:`CLAP_LABELS`, the arm
    closing at 1 m/s onto the board) appended to the markers, and its click added to ``audio`` in
    place."""
    t_clap = ck.audio_lead_s - 0.5  # audio time
    t_mocap = (t_clap - ck.mocap_offset_s) / (1 + ck.mocap_drift)
    k = np.arange(len(clean))
    dt = k / fps - t_mocap
    base = clean[:, labels.index("SACR")].mean(0) + np.array([0.3, 0.6, 0.1])
    near = np.abs(dt) < 0.5
    arm = np.full((len(clean), 3), np.nan)
    board = np.full((len(clean), 3), np.nan)
    board[near] = base
    # The arm closes at 1 m/s onto the board and opens again (contact at dt = 0).
    arm[near] = base + np.abs(dt[near, None]) * np.array([0.0, 0.0, 1.0]) * 1.0
    clean = np.concatenate([clean, arm[:, None], board[:, None]], 1)
    i = int(round(t_clap * sr))
    burst = int(0.015 * sr)
    click = 0.8 * rng.standard_normal(burst) * np.exp(-np.arange(burst) / (0.004 * sr))
    audio[i : i + burst] += click.astype(np.float32)
    return labels + list(CLAP_LABELS), clean


def _write_recording_files(
    tmp: Path, name: str, take: Take, formats: tuple[str, ...], labels: list[str], pts: np.ndarray, fps: float,
    audio: np.ndarray, sr: int, midi, ck: Clocks, trc_up: str,
) -> dict[str, Path]:
    """The recording's files in ``tmp``: the marker files (C3D with the mocap's start timecode), the
    audio (with its Broadcast WAV timecode), the MIDI and the sidecar. Returns ``{kind: path}``."""
    written: dict[str, Path] = {}
    tc = ck.audio_start_timecode_s + ck.mocap_offset_s if ck.timecode else None
    if "c3d" in formats:
        written["c3d"] = mk.write_c3d(
            tmp / f"{name}.c3d", labels, pts, fps, subject=take.performer, timecode_s=tc, timecode_rate=TIMECODE_RATE
        )
    if "trc" in formats:
        written["trc"] = mk.write_trc(tmp / f"{name}.trc", labels, pts, fps, up=trc_up)
    sf.write(tmp / f"{name}.wav", audio, sr, subtype="PCM_16")
    if ck.timecode:
        from violin_lightning.data.importers.align import add_bwf_time_reference

        add_bwf_time_reference(tmp / f"{name}.wav", ck.audio_start_timecode_s)
    written["audio"] = tmp / f"{name}.wav"
    midi.write(str(tmp / f"{name}.mid"))
    written["midi"] = tmp / f"{name}.mid"
    (tmp / f"{name}.json").write_text(json.dumps({"performer": take.performer, "piece": take.piece}, indent=2))
    written["sidecar"] = tmp / f"{name}.json"
    return written


def _midi_on_clock(midi, lead_s: float, offset_s: float, drift: float):
    """The take's MIDI with times ``(t + lead_s - offset_s) / (1 + drift)``."""
    import pretty_midi

    out = pretty_midi.PrettyMIDI(initial_tempo=120.0)
    for inst in midi.instruments:
        new = pretty_midi.Instrument(program=inst.program, is_drum=inst.is_drum, name=inst.name)
        for n in inst.notes:
            s = (n.start + lead_s - offset_s) / (1 + drift)
            e = (n.end + lead_s - offset_s) / (1 + drift)
            new.notes.append(pretty_midi.Note(velocity=n.velocity, pitch=n.pitch, start=max(s, 0.0),
                                              end=max(e, s + 1e-3)))
        out.instruments.append(new)
    return out


def write_recordings(
    take_dirs: list[os.PathLike | str],
    out_dir: os.PathLike | str,
    formats: tuple[str, ...] = ("c3d",),
    noise_mm: float = 1.0,
    occluded_fraction: float = 0.1,
    seed: int = 0,
    overwrite: bool = False,
) -> list[Path]:
    """:func:`write_recording` for each take directory (recordings named after the takes), with a
    progress bar; recordings whose marker files exist are kept unless ``overwrite``. Returns the
    first marker file of each recording."""
    from tqdm.auto import tqdm

    out_dir = Path(out_dir)
    out = []
    for k, d in enumerate(tqdm(list(take_dirs), desc="marker recordings", unit="take")):
        d = Path(d)
        first = out_dir / f"{d.name}.{formats[0]}"
        if first.exists() and not overwrite:
            out.append(first)
            continue
        take = Take.load(d)
        paths, _ = write_recording(
            take, out_dir, name=d.name, formats=formats, noise_mm=noise_mm, occluded_fraction=occluded_fraction,
            seed=seed * 1009 + k,
        )  # fmt: skip
        out.append(paths[formats[0]])
    return out


def write_bvh_recording(
    take: Take, out_dir: os.PathLike | str, name: str | None = None, noise_mm: float = 1.0, seed: int = 0
) -> dict[str, Path]:
    """``take`` as a BVH recording: ``<name>.bvh`` (the joints through ``export.write_bvh``, which
    fixes bone lengths), ``<name>_instruments.c3d`` (only the violin's and bow's markers), and the
    audio, MIDI, sidecar and static trial of :func:`write_recording`. Returns ``{kind: path}``."""
    from violin_lightning import export

    out_dir = Path(out_dir)
    name = name or take.name or "take"
    paths, _ = write_recording(take, out_dir, name=name, noise_mm=noise_mm, occluded_fraction=0.0, seed=seed)
    md = mk.read_c3d(paths.pop("c3d"))
    keep = [k for k, lab in enumerate(md.labels) if lab in VIOLIN_TEMPLATE or lab in BOW_TEMPLATE]
    inst = mk.write_c3d(
        out_dir / f"{name}_instruments.c3d", [md.labels[k] for k in keep], md.points[:, keep], md.fps,
        subject=take.performer, timecode_s=md.start_timecode_s, timecode_rate=md.timecode_rate,
    )  # fmt: skip
    (out_dir / f"{name}.c3d").unlink()
    bvh_tmp = out_dir / f".{name}.tmp.bvh"
    export.write_bvh(bvh_tmp, take.joints, take.fps)
    os.replace(bvh_tmp, out_dir / f"{name}.bvh")
    return {**paths, "bvh": out_dir / f"{name}.bvh", "instruments": inst}
