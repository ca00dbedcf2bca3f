"""The synthetic violinist: a procedural performer that turns a :class:`~violin_lightning.data.score.Score`
into a :class:`~violin_lightning.data.take.Take` (73-joint motion, violin and bow poses, audio, MIDI),
grounded in the instrument geometry of :mod:`violin_lightning.instrument`, and the ``violin-synth``
dataset command.

How a take is made (all lengths in metres, times in seconds, angles in radians unless named ``_deg``):

* **Timing.** The score is checked (:func:`violin_lightning.data.scores.validate_score`), grouped into
  events (a note or a double stop), shifted by :data:`LEAD_IN_S` and warped by the performer's rubato
  (a smooth, monotone tempo curve). The take's MIDI is this *performed* score, so motion, audio and
  MIDI agree.
* **Left hand.** :func:`~violin_lightning.instrument.plan_fingering` chooses string, hand base and
  finger per event. The stopping fingertip lands on its string at ``d = L(1 − 2^(−n/12))`` from the
  nut, ``press_mm`` above the string along the violin z; the other fingers hover ``hover_mm`` above
  their nominal stops ``base + (0, 2, 4, 5)``. Landing and lifting are quintic ramps centred on the
  onset; a finger moves along or across the strings only while lifted (or slides while pressed when
  it stops consecutive notes). Vibrato is an oscillation of the stop (semitones), ramped in after
  ``vibrato_delay_s`` on notes longer than :data:`VIBRATO_MIN_S`. A shift moves the hand base (and
  the arm) by a quintic blend that ends at the onset. The fingers are circular-arc chains (the DIP
  flexes with the PIP); the arm is a two-bone chain with the elbow under the instrument.
* **Right arm.** Strokes are single events or slur groups (``Note.slur``); their direction
  alternates. Per event the dynamics map gives speed and bow-bridge distance
  (:func:`~violin_lightning.instrument.bowing_for_velocity`), scaled by the performer's bow usage;
  a stroke's hair is budgeted (``∫v dt`` within the hair left in its direction, with one-stroke look
  ahead) and, when the speed is scaled, the contact point moves so that the loudness ``|v|/beta`` is
  kept. Speed is zero at each reversal (the onset) with quintic attack and release ramps (acceleration
  about :data:`MAX_ACCEL`), a repeated pitch inside a slur gets a portato stop. The string is a
  continuous coordinate blended by a quintic crossing that ends just after the onset; it sets both
  the contact point and the inclination. In rests of :data:`RETAKE_MIN_S` or more the bow lifts and
  is carried back toward the middle of the hair. The right hand is rigid in the bow frame at the
  frog (flexing a little toward the frog, pronating toward the tip) and the arm is a two-bone chain
  whose elbow height follows the string.
* **Body.** The violin rests on the left collarbone and sways (spline noise through random keys,
  a loudness-locked swell, a counter-roll toward the bow); the torso turns, leans and breathes; the
  head is locked to the chinrest; the feet stay planted and the knees follow the pelvis.

Every trajectory is C2: piecewise-constant plans are joined by quintic (or higher) blends and
random motion is a quintic spline through random keys.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.score import Note, Score
from violin_lightning.data.take import Take

#: Silence before the first note (s), so that the first landing and attack are inside the take.
LEAD_IN_S = 0.3
#: Silence after the last note (s).
TAIL_S = 0.5
#: Notes whose onsets lie this close form one double stop (s).
CHORD_TOLERANCE_S = 0.03
#: Consecutive notes of one slur group stay in one stroke when the gap between them is shorter (s).
SLUR_GAP_S = 0.05
#: Rests at least this long lift the bow and carry it back toward the middle of the hair (s).
RETAKE_MIN_S = 0.25
#: Vibrato is applied to notes at least this long (s).
VIBRATO_MIN_S = 0.3
#: Bow acceleration limit of the attack and release ramps (m/s²).
MAX_ACCEL = 20.0
#: Usable part of the hair (contact coordinate from the frog, m).
HAIR_MIN, HAIR_MAX = 0.03, 0.62
#: The bow stops this long before a repeated pitch inside a slur (portato, s).
PORTATO_STOP_S = 0.04
#: Bow lift in rests (m).
LIFT = 0.03
#: Bow time grid oversampling (the bow position is the integral of the speed on this finer grid).
OVERSAMPLE = 8

_AUDIO_BACKENDS = ("numpy", "fluidsynth", "silent")


# =============================================================================================
# Performers
# =============================================================================================


@dataclass(frozen=True)
class PerformerStyle:
    """Style parameters of one synthetic performer (units in the names)."""

    name: str
    sway_deg: float  # violin sway amplitude (each angle)
    sway_cm: float  # violin translation sway
    sway_rate_hz: float  # key rate of the sway noise
    body_sway_deg: float  # torso turn and lean amplitude
    breath_rate_hz: float
    bow_usage: float  # bow speed scale (1 = the dynamics map)
    rubato: float  # relative tempo deviation (std of the tempo curve)
    violin_yaw_deg: float  # posture: scroll left of forward
    violin_pitch_deg: float  # posture: scroll above horizontal
    violin_roll_deg: float  # posture: top plate rolled toward the bow
    height: float  # body scale
    elbow_raise: float  # right elbow height gain over the strings
    vibrato_rate_hz: float
    vibrato_width_semitones: float  # peak deviation
    vibrato_delay_s: float
    hover_mm: float  # lifted fingertip height above the strings
    press_mm: float  # stopping fingertip height above the string (pad thickness)
    bow_tilt_deg: float  # stick tilt toward the scroll
    bow_skew_deg: float  # mean skew of the hair from parallel to the bridge

    def as_dict(self) -> dict:
        return asdict(self)


_STYLE_RANGES: dict[str, tuple[float, float]] = {
    "sway_deg": (1.5, 4.5),
    "sway_cm": (0.5, 1.8),
    "sway_rate_hz": (0.3, 0.9),
    "body_sway_deg": (1.0, 4.0),
    "breath_rate_hz": (0.2, 0.33),
    "bow_usage": (0.75, 1.3),
    "rubato": (0.0, 0.08),
    "violin_yaw_deg": (32.0, 45.0),
    "violin_pitch_deg": (10.0, 22.0),
    "violin_roll_deg": (20.0, 33.0),
    "height": (0.94, 1.06),
    "elbow_raise": (0.6, 1.4),
    "vibrato_rate_hz": (5.0, 6.5),
    "vibrato_width_semitones": (0.15, 0.3),
    "vibrato_delay_s": (0.15, 0.3),
    "hover_mm": (14.0, 20.0),
    "press_mm": (3.0, 6.0),
    "bow_tilt_deg": (5.0, 18.0),
    "bow_skew_deg": (0.0, 4.0),
}


def performer_styles(n: int = 6, seed: int = 0) -> list[PerformerStyle]:
    """``n`` distinct performers (names ``p0..p{n-1}``). Each parameter is drawn from its range by a
    Latin-hypercube design (one stratum per performer, shuffled per parameter), so that every
    parameter spreads over its range and the performer ID carries information. Deterministic."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    rng = np.random.default_rng([int(seed), 0x5E7])
    cols = {}
    for key, (lo, hi) in _STYLE_RANGES.items():
        u = (rng.permutation(n) + rng.uniform(0.15, 0.85, n)) / n
        cols[key] = lo + (hi - lo) * u
    return [PerformerStyle(name=f"p{i}", **{k: float(v[i]) for k, v in cols.items()}) for i in range(n)]


def neutral_style() -> PerformerStyle:
    """A performer in the middle of every style range (the guide's default when no performer's style
    is known)."""
    return PerformerStyle(name="neutral", **{k: 0.5 * (lo + hi) for k, (lo, hi) in _STYLE_RANGES.items()})


# =============================================================================================
# Smooth building blocks
# =============================================================================================


def quintic(x: np.ndarray) -> np.ndarray:
    """The C2 quintic blend ``6x⁵ − 15x⁴ + 10x³`` on [0, 1] (clamped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def _blend_steps(t: np.ndarray, v0: float, deltas, starts, ends) -> np.ndarray:
    """``v0 + Σ_k Δ_k · quintic((t − start_k)/(end_k − start_k))`` for sorted ``t`` ``[T]``;
    ``deltas`` may be ``[K]`` or ``[K, C]`` (vector steps) -> ``[T]`` or ``[T, C]``."""
    deltas = np.asarray(deltas, dtype=np.float64)
    shape = (len(t),) + deltas.shape[1:]
    out = np.zeros(shape) + v0
    nonzero = np.any(deltas.reshape(len(deltas), -1) != 0, axis=1) if len(deltas) else []
    for d, s, e, nz in zip(deltas, starts, ends, nonzero):
        if not nz:
            continue
        e = max(e, s + 1e-6)
        i0, i1 = np.searchsorted(t, [s, e])
        if i1 < len(t):
            out[i1:] += d
        if i1 > i0:
            w = quintic((t[i0:i1] - s) / (e - s))
            out[i0:i1] += w.reshape((-1,) + (1,) * (deltas.ndim - 1)) * d
    return out


def spline_noise(
    rng: np.random.Generator, t: np.ndarray, rate_hz: float, std: float | np.ndarray, channels: int = 1
) -> np.ndarray:
    """Smooth random motion ``[T, channels]``: a quintic (C4) spline through zero-mean Gaussian keys
    spaced about ``1/rate_hz`` apart (jittered), std ``std`` per channel."""
    # Keys on whole seconds of the span, so that one seed gives one function at any frame rate.
    t0, t1 = np.floor(float(t[0])) - 2.0 / rate_hz, np.ceil(float(t[-1]) + 0.05) + 2.0 / rate_hz
    n = max(int(np.ceil((t1 - t0) * rate_hz)) + 1, 7)
    keys = np.linspace(t0, t1, n)
    keys[1:-1] += rng.uniform(-0.25, 0.25, n - 2) / rate_hz
    vals = rng.normal(0.0, 1.0, (n, channels)) * np.asarray(std, dtype=np.float64)
    return make_interp_spline(keys, vals, k=5)(t)


def _arc_table() -> tuple[np.ndarray, np.ndarray]:
    h = np.linspace(1e-4, np.pi - 1e-3, 4096)
    return (np.sin(h) / h)[::-1], h[::-1]


_ARC_RATIO, _ARC_H = _arc_table()


def arc_chain(base: np.ndarray, tip: np.ndarray, bulge: np.ndarray, lengths: Sequence[float]) -> np.ndarray:
    """Joints ``[F, len(lengths)+1, 3]`` of a curled digit from ``base [F,3]`` to ``tip [F,3]``: the
    joints lie on a circular arc (so every joint flexes in proportion to its bone) in the plane of
    the chord and ``bulge`` (the dorsal side, ``[F,3]`` or ``[3]``), at arc lengths equal to the bones.
    A chord longer than 0.995 of the digit is shortened toward the base (the tip falls short)."""
    base = np.asarray(base, dtype=np.float64)
    chord = np.asarray(tip, dtype=np.float64) - base
    total = float(sum(lengths))
    c = np.linalg.norm(chord, axis=-1, keepdims=True)
    c_eff = np.minimum(c, 0.995 * total)
    u = chord / np.maximum(c, 1e-9)
    n = np.broadcast_to(np.asarray(bulge, dtype=np.float64), chord.shape)
    n = n - (n * u).sum(-1, keepdims=True) * u
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    h = np.interp(c_eff[..., 0] / total, _ARC_RATIO, _ARC_H)[..., None]  # half angle
    r = c_eff / (2.0 * np.sin(h))
    cum = np.concatenate([[0.0], np.cumsum(lengths)]) / total
    # Arc parametrised from the base: centre C = base + (c/2) u − r cos(h) n; the point at angle
    # φ from the base direction: C + r (−sin(h−φ)·(−u)... written with the chord frame (u, n):
    phi = 2.0 * h[..., None, :] * cum[None, :, None]  # [F, J, 1]
    ang = h[..., None, :] - phi  # angle from the perpendicular bisector
    centre = base + 0.5 * c_eff * u - r * np.cos(h) * n
    pts = centre[:, None, :] + r[:, None, :] * (-np.sin(ang) * u[:, None, :] + np.cos(ang) * n[:, None, :])
    return pts


def two_link_elbow(
    shoulder: np.ndarray, wrist: np.ndarray, pole: np.ndarray, upper: float, fore: float
) -> np.ndarray:
    """Elbows ``[F,3]`` of a two-bone arm (``upper``, ``fore`` m) from ``shoulder`` to ``wrist``,
    bending toward ``pole`` (``[F,3]`` or ``[3]``); wrists out of reach straighten the arm."""
    d = wrist - shoulder
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / dist
    dc = np.clip(dist, abs(upper - fore) + 1e-6, upper + fore - 1e-6)
    a = (upper**2 - fore**2 + dc**2) / (2 * dc)
    h = np.sqrt(np.maximum(upper**2 - a**2, 0.0))
    p = np.broadcast_to(pole, d.shape)
    p = p - (p * u).sum(-1, keepdims=True) * u
    p = p / np.linalg.norm(p, axis=-1, keepdims=True)
    return shoulder + a * u + h * p


# =============================================================================================
# Events and the performed score
# =============================================================================================


@dataclass
class Events:
    """A score as the violinist plays it: events (a note or a double stop) of a monophonic line."""

    start: np.ndarray  # [E] s (performed)
    end: np.ndarray  # [E]
    pitches: list[tuple[int, ...]]
    velocity: np.ndarray  # [E]
    slur: np.ndarray  # [E] group id or -1


def group_events(score: Score) -> Events:
    """The score's notes as :class:`Events`: notes starting within :data:`CHORD_TOLERANCE_S` of each
    other form one event (at most the top two pitches: a double stop), and each event ends where the
    next begins."""
    notes = sorted(score.notes, key=lambda n: (n.start, n.pitch))
    groups: list[list[Note]] = []
    for n in notes:
        if groups and abs(n.start - groups[-1][0].start) < CHORD_TOLERANCE_S:
            groups[-1].append(n)
        else:
            groups.append([n])
    start, end, pitches, vel, slur = [], [], [], [], []
    for g in groups:
        g = sorted(g, key=lambda n: n.pitch)[-2:]  # at most a double stop: the top two
        ps = tuple(sorted({n.pitch for n in g}))
        start.append(g[0].start)
        end.append(max(n.end for n in g))
        pitches.append(ps)
        vel.append(float(np.mean([n.velocity for n in g])))
        slur.append(max(n.slur for n in g))
    start, end = np.array(start), np.array(end)
    end[:-1] = np.minimum(end[:-1], start[1:])  # monophonic line of events
    return Events(start, end, pitches, np.array(vel), np.array(slur, np.int64))


def finger_events(ev: Events, fps: float, name: str = "score") -> ins.Fingering:
    """Make ``ev`` playable at ``fps`` (each event at least a frame long, none overlapping the next;
    in place) and plan its fingering with :func:`instrument.plan_fingering` (shifts inside slurs cost
    more). ``ValueError`` naming ``name`` when a pitch cannot be played."""
    ev.end = np.maximum(ev.end, ev.start + 1.0 / fps)
    ev.end[:-1] = np.minimum(ev.end[:-1], ev.start[1:])
    join = np.zeros(len(ev.start), bool)
    join[1:] = (ev.slur[1:] >= 0) & (ev.slur[1:] == ev.slur[:-1])
    try:
        return ins.plan_fingering(ev.pitches, ev.end - ev.start, join)
    except ValueError as e:
        raise ValueError(f"score {name!r}: {e}") from e


def _rubato_warp(rng: np.random.Generator, times: np.ndarray, amount: float, t_end: float) -> np.ndarray:
    """Monotone time warp: integral of a smooth tempo factor ``exp(amount · noise)``."""
    if amount <= 0:
        return times
    grid = np.linspace(0.0, t_end + 1.0, int((t_end + 1.0) * 50) + 8)
    rate = np.exp(amount * spline_noise(rng, grid, 0.25, 1.0)[:, 0])
    warped = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(grid))])
    return np.interp(times, grid, warped)


# =============================================================================================
# The take
# =============================================================================================

# Rest posture (world: z up, the performer faces +y, x to the performer's right; metres).
_BODY_REST: dict[str, tuple[float, float, float]] = {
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
_THIGH, _SHIN = 0.43, 0.44
_UPPER_ARM, _FOREARM = 0.30, 0.27
#: The violin's back under the lower bout (violin frame) rests on the collarbone here (world).
_VIOLIN_REST_LOCAL = np.array([-0.12, 0.0, ins.BODY_TOP_Z - 0.040])
_VIOLIN_REST_WORLD = np.array([-0.085, 0.07, 1.47])
#: The chinrest (violin frame), left of the tailpiece, where the jaw rests.
_CHINREST_LOCAL = np.array([-0.135, 0.045, ins.BODY_TOP_Z + 0.022])
_HEAD_FROM_CHIN = np.array([0.035, -0.030, 0.075])
_HEAD_TOP_DIR = np.array([-0.30, 0.22, 0.93]) / np.linalg.norm([-0.30, 0.22, 0.93])

_FINGER_LENGTHS = {
    "index": (0.045, 0.025, 0.020),
    "middle": (0.050, 0.030, 0.022),
    "ring": (0.047, 0.028, 0.021),
    "little": (0.037, 0.021, 0.018),
}
_THUMB_LENGTHS = (0.045, 0.033, 0.028)
# Left hand in first position (hand base 2), violin frame.
_L_MCP = {
    "index": np.array([0.306, -0.030, -0.036]),
    "middle": np.array([0.288, -0.033, -0.039]),
    "ring": np.array([0.270, -0.033, -0.040]),
    "little": np.array([0.254, -0.030, -0.040]),
}
_L_WRIST = np.array([0.262, -0.048, -0.122])
_L_THUMB_CMC = np.array([0.270, -0.030, -0.100])
_L_THUMB_TIP = np.array([0.296, 0.016, -0.040])
_L_BASE_REF = 2.0
# Right hand on the frog, bow frame (x toward the tip, z toward the stick, y toward the player).
_R_MCP = {
    "index": np.array([0.062, 0.026, 0.058]),
    "middle": np.array([0.042, 0.030, 0.062]),
    "ring": np.array([0.023, 0.029, 0.060]),
    "little": np.array([0.006, 0.025, 0.054]),
}
_R_TIP = {
    "index": np.array([0.088, -0.020, 0.010]),
    "middle": np.array([0.048, -0.016, 0.004]),
    "ring": np.array([0.024, -0.014, 0.008]),
    "little": np.array([0.004, 0.000, 0.030]),
}
_R_WRIST = np.array([0.005, 0.075, 0.115])
_R_THUMB_CMC = np.array([0.012, 0.060, 0.070])
_R_THUMB_TIP = np.array([0.024, 0.004, 0.009])


def _assemble_hand(wrist, mcp, tips, finger_bulge, thumb_cmc, thumb_tip, thumb_bulge, palm_normal) -> dict:
    """Hand-local joint name -> ``[F,3]`` points (arc chains for the digits, palm markers)."""
    out = {"wrist": wrist}
    thumb = arc_chain(thumb_cmc, thumb_tip, thumb_bulge, _THUMB_LENGTHS)
    for j, name in enumerate(sk.THUMB_JOINTS):
        out[f"thumb_{name}"] = thumb[:, j]
    for f in sk.FINGERS:
        chain = arc_chain(mcp[f], tips[f], finger_bulge, _FINGER_LENGTHS[f])
        for j, name in enumerate(sk.FINGER_JOINTS):
            out[f"{f}_{name}"] = chain[:, j]
    pn = palm_normal / np.linalg.norm(palm_normal, axis=-1, keepdims=True)
    out["palm_index_base"] = wrist + 0.22 * (mcp["index"] - wrist) + 0.008 * pn
    out["palm_little_base"] = wrist + 0.22 * (mcp["little"] - wrist) + 0.008 * pn
    centre = 0.5 * wrist + 0.25 * (mcp["middle"] + mcp["ring"])
    out["palm_centre"] = centre + 0.012 * pn
    out["hand_back"] = centre - 0.018 * pn
    return out


def _string_point(sigma: np.ndarray, semitone: np.ndarray) -> np.ndarray:
    """Stop point ``[...,3]`` at continuous string coordinate ``sigma`` (0 = G .. 3 = E; fractions
    lie between strings) and continuous semitone."""
    s0 = np.clip(np.floor(sigma), 0, 2).astype(np.int64)
    f = (sigma - s0)[..., None]
    return (1 - f) * ins.stop_point(s0, semitone) + f * ins.stop_point(s0 + 1, semitone)


def contact_of(sigma: np.ndarray, beta: np.ndarray) -> np.ndarray:
    B, _ = ins.string_endpoints()
    u = ins.string_directions()
    s0 = np.clip(np.floor(sigma), 0, 2).astype(np.int64)
    f = (sigma - s0)[..., None]
    Bs = (1 - f) * B[s0] + f * B[s0 + 1]
    us = (1 - f) * u[s0] + f * u[s0 + 1]
    return Bs + beta[..., None] * us


def inclination_of(sigma: np.ndarray) -> np.ndarray:
    return np.deg2rad(np.interp(sigma, [0, 1, 2, 3], ins.STRING_INCLINATION_DEG))


def bow_plan(ev: Events, fing: ins.Fingering, style: PerformerStyle, t_end: float, fps: int, rng):
    """The bow: per frame contact coordinate ``a``, signed speed, string coordinate, beta, lift."""
    E = len(ev.start)
    tf = np.arange(int(round(t_end * fps)) * OVERSAMPLE) / (fps * OVERSAMPLE)
    sigma_e = fing.string + np.where(fing.strings[:, 1] >= 0, 0.5, 0.0)
    v_dyn, beta_dyn = ins.bowing_for_velocity(ev.velocity)
    v_e = style.bow_usage * v_dyn
    beta_e = np.clip(style.bow_usage * beta_dyn, *ins.BETA_LIMITS)
    dur = ev.end - ev.start
    # Strokes.
    join = np.zeros(E, bool)
    join[1:] = (ev.slur[1:] >= 0) & (ev.slur[1:] == ev.slur[:-1]) & (ev.start[1:] - ev.end[:-1] < SLUR_GAP_S)
    stroke_of = np.cumsum(~join) - 1
    n_str = int(stroke_of[-1]) + 1
    speed = np.zeros_like(tf)
    direction = np.zeros_like(tf)
    speed_scale = np.ones(E)
    strokes = []
    for j in range(n_str):
        idx = np.flatnonzero(stroke_of == j)
        t0, t1 = ev.start[idx[0]], ev.end[idx[-1]]
        i0, i1 = np.searchsorted(tf, [t0, t1])
        tt = tf[i0:i1]
        # Per-event speed inside the stroke, blended around interior onsets.
        ons = ev.start[idx[1:]]
        rb = np.minimum(0.02, 0.3 * np.minimum(dur[idx[1:]], dur[idx[:-1]]))
        vv = _blend_steps(tt, v_e[idx[0]], np.diff(v_e[idx]), ons - rb, ons + rb)
        ra = float(np.clip(1.875 * v_e[idx[0]] / MAX_ACCEL, 0.03, 0.06))
        ra = min(ra, 0.4 * dur[idx[0]])
        rr = float(np.clip(1.875 * v_e[idx[-1]] / MAX_ACCEL, 0.03, 0.06))
        rr = min(rr, 0.4 * dur[idx[-1]])
        env = quintic((tt - t0) / ra) * quintic((t1 - tt) / rr)
        # Portato: a stop (speed 0 for PORTATO_STOP_S) before a repeated pitch inside the slur.
        for k in range(1, len(idx)):
            if ev.pitches[idx[k]] == ev.pitches[idx[k - 1]]:
                on = ev.start[idx[k]]
                r = min(0.04, 0.3 * dur[idx[k]], 0.3 * dur[idx[k - 1]])
                p = min(PORTATO_STOP_S, 0.3 * dur[idx[k - 1]])
                env = env * (1.0 - quintic((tt - (on - p - r)) / r) + quintic((tt - on) / r))
        strokes.append((idx, i0, i1, vv * env))
    # Hair budget with one-stroke look-ahead, retakes in long rests.
    lengths = np.array(
        [np.trapezoid(s[3], dx=1.0 / (fps * OVERSAMPLE)) if len(s[3]) > 1 else 0.0 for s in strokes]
    )
    a_knots_t, a_knots_v = [], []  # retake motions (time window, from, to)
    pos = HAIR_MIN + 0.1
    d = 1.0
    lift_deltas, lift_starts, lift_ends = [], [], []
    for j, (idx, i0, i1, prof) in enumerate(strokes):
        if j > 0:
            d = -d
            prev_end = ev.end[strokes[j - 1][0][-1]]
            rest = ev.start[idx[0]] - prev_end
            if rest >= RETAKE_MIN_S:
                want = 0.5 * (HAIR_MIN + HAIR_MAX) - d * 0.5 * min(lengths[j], HAIR_MAX - HAIR_MIN)
                want = float(np.clip(want, HAIR_MIN, HAIR_MAX))
                a_knots_t.append((prev_end + 0.05, ev.start[idx[0]] - 0.07))
                a_knots_v.append((pos, want))
                lift_deltas += [LIFT, -LIFT]
                lift_starts += [prev_end + 0.01, ev.start[idx[0]] - 0.10]
                lift_ends += [prev_end + 0.07, ev.start[idx[0]] - 0.03]
                pos = want
        else:
            pos = float(
                np.clip(
                    0.5 * (HAIR_MIN + HAIR_MAX) - 0.5 * min(lengths[0], HAIR_MAX - HAIR_MIN),
                    HAIR_MIN,
                    HAIR_MAX,
                )
            )
        avail = (HAIR_MAX - pos) if d > 0 else (pos - HAIR_MIN)
        opp = (pos - HAIR_MIN) if d > 0 else (HAIR_MAX - pos)
        L = lengths[j]
        upper = 0.97 * avail
        lower = 0.0
        if j + 1 < n_str:
            nxt_idx = strokes[j + 1][0]
            rest_next = ev.start[nxt_idx[0]] - ev.end[idx[-1]]
            if rest_next < RETAKE_MIN_S:
                lower = min(lengths[j + 1], 0.9 * (HAIR_MAX - HAIR_MIN)) - opp
        target = min(max(L, lower), upper) if lower <= upper else upper
        f = float(np.clip(target / max(L, 1e-9), 0.05, 2.5))
        speed[i0:i1] = prof * f
        direction[i0:i1] = d
        speed_scale[idx] = f
        pos = pos + d * L * f
    signed = speed * direction
    a = np.concatenate([[0.0], np.cumsum(0.5 * (signed[1:] + signed[:-1]))]) / (fps * OVERSAMPLE)
    # Start position and retakes (moves in the air) as quintic blends.
    a0 = float(
        np.clip(0.5 * (HAIR_MIN + HAIR_MAX) - 0.5 * min(lengths[0], HAIR_MAX - HAIR_MIN), HAIR_MIN, HAIR_MAX)
    )
    if a_knots_t:
        # Each retake moves the bow from where it is to the wanted place; the integral of the speed
        # is unchanged in rests, so the jump is (want − current) at that time.
        deltas, st, en = [], [], []
        offset = a0
        for (ts, te), (_frm, want) in zip(a_knots_t, a_knots_v):
            cur = offset + np.interp(ts, tf, a)
            deltas.append(want - cur)
            st.append(ts)
            en.append(max(te, ts + 0.02))
            offset += want - cur
        a = a + _blend_steps(tf, a0, deltas, st, en)
    else:
        a = a + a0
    # Speed scale trades for contact point (keep |v|/beta): beta' = beta·f.
    beta_e = np.clip(beta_e * speed_scale, *ins.BETA_LIMITS)
    # String coordinate: crossing blends ending just after the onset (in rests: inside the rest).
    starts, ends = [], []
    for e in range(1, E):
        on = ev.start[e]
        gap = on - ev.end[e - 1]
        if gap >= RETAKE_MIN_S:
            starts.append(ev.end[e - 1] + 0.08)
            ends.append(on - 0.12)
        else:
            tb = min(0.06, 0.5 * dur[e - 1] + gap, 0.5 * dur[e])
            starts.append(on - 0.75 * tb)
            ends.append(on + 0.25 * tb)
    sigma = _blend_steps(tf, sigma_e[0], np.diff(sigma_e), starts, ends)
    bstart = [
        ev.start[e] - 0.03 if ev.start[e] - ev.end[e - 1] < RETAKE_MIN_S else ev.end[e - 1] + 0.08
        for e in range(1, E)
    ]
    bend = [
        ev.start[e] + 0.03 if ev.start[e] - ev.end[e - 1] < RETAKE_MIN_S else ev.start[e] - 0.12
        for e in range(1, E)
    ]
    beta = _blend_steps(tf, beta_e[0], np.diff(beta_e), bstart, bend)
    loud = np.where(speed > 0, ins.bow_loudness(speed, beta), 0.0)
    # Lift: off the string before the first note and after the last; in long rests.
    first, last = ev.start[0], ev.end[-1]
    lift_deltas = [-LIFT, *lift_deltas, LIFT]
    lift_starts = [first - 0.10, *lift_starts, last + 0.02]
    lift_ends = [first - 0.03, *lift_ends, last + 0.08]
    lift = _blend_steps(tf, LIFT, lift_deltas, lift_starts, lift_ends)
    sl = slice(None, None, OVERSAMPLE)
    return a[sl], signed[sl], sigma[sl], beta[sl], lift[sl], loud[sl]


def finger_plan(
    ev: Events, fing: ins.Fingering, style: PerformerStyle, t: np.ndarray, rng
) -> tuple[np.ndarray, np.ndarray]:
    """Left fingertips ``[F, 4, 3]`` (violin frame) and the hand base ``[F]`` (semitones)."""
    E = len(ev.start)
    dur = ev.end - ev.start
    # Segments: events, and rests (gaps of 30 ms or more) in which every finger hovers.
    seg_t, seg_ev = [], []
    for e in range(E):
        seg_t.append(ev.start[e])
        seg_ev.append(e)
        nxt = ev.start[e + 1] if e + 1 < E else np.inf
        if nxt - ev.end[e] >= 0.03:
            seg_t.append(ev.end[e])
            seg_ev.append(-1)
    seg_t = np.array(seg_t)
    seg_ev = np.array(seg_ev)
    S = len(seg_t)
    seg_len = np.diff(np.concatenate([seg_t, [seg_t[-1] + 1.0]]))
    # Hand base per segment (rests keep the previous base), blended to end at the onset.
    base_s = np.empty(S)
    cur = float(fing.base[0])
    for i in range(S):
        if seg_ev[i] >= 0:
            cur = float(fing.base[seg_ev[i]])
        base_s[i] = cur
    ts = np.minimum(0.08, 0.5 * seg_len[:-1])
    hb = _blend_steps(t, base_s[0], np.diff(base_s), seg_t[1:] - ts, seg_t[1:])
    # Per finger and segment: pressed?, offset from the hand base, string coordinate.
    pressed = np.zeros((S, 4))
    offset = np.tile(np.array(ins.FINGER_OFFSETS, float), (S, 1))
    sig = np.zeros((S, 4))
    cur_sig = float(fing.string[0])
    for i in range(S):
        e = seg_ev[i]
        if e >= 0:
            cur_sig = float(fing.string[e])
            for j in range(2):
                k = int(fing.finger[e, j])
                if fing.strings[e, j] >= 0 and k > 0:
                    pressed[i, k - 1] = 1.0
                    offset[i, k - 1] = fing.semitone[e, j] - fing.base[e]
                    sig[i, k - 1] = fing.strings[e, j]
                    if j == 1 and k == fing.finger[e, 0]:  # a fifth: one finger across both strings
                        sig[i, k - 1] = fing.strings[e, 0] + 0.5
        for k in range(4):
            if pressed[i, k] == 0:
                sig[i, k] = cur_sig
    # Vibrato (semitones) on long stopped notes: ramped in after the delay, out before the end.
    vib = np.zeros_like(t)
    phase_rate = 2 * np.pi * style.vibrato_rate_hz
    rate_wobble = 1.0 + 0.03 * spline_noise(rng, t, 0.5, 1.0)[:, 0]
    phase = np.cumsum(phase_rate * rate_wobble) * (t[1] - t[0] if len(t) > 1 else 0.0) + rng.uniform(
        0, 2 * np.pi
    )
    for e in range(E):
        if dur[e] < VIBRATO_MIN_S or (fing.finger[e] <= 0).all():
            continue
        on, off = ev.start[e], ev.end[e]
        d0 = on + style.vibrato_delay_s
        env = quintic((t - d0) / 0.2) * quintic((off - 0.1 - t) / 0.1)
        vib += style.vibrato_width_semitones * env * np.sin(phase)
    tips = np.zeros((len(t), 4, 3))
    press_h = style.press_mm / 1000.0
    hover_h = style.hover_mm / 1000.0 + np.array([0.0, 0.002, 0.001, -0.001])
    for k in range(4):
        p = pressed[:, k]
        # Landing/lifting: quintic ramps about the segment boundary; the new finger lands a little
        # before the old one lifts (both are briefly down; the one nearer the bridge sounds).
        r = np.minimum(0.02, 0.25 * np.minimum(seg_len[:-1], seg_len[1:]))
        bt = seg_t[1:]
        dp = np.diff(p)
        lag = np.where(dp > 0, -0.5 * r, 0.5 * r)
        w = _blend_steps(t, p[0], dp, bt + lag - r, bt + lag + r)
        # Moves: while lifted (before a landing, after a lift) or sliding while pressed.
        tm = np.minimum(0.05, 0.4 * np.minimum(seg_len[:-1], seg_len[1:]))
        mstart = np.where(dp > 0, bt + lag - r - tm, np.where(dp < 0, bt + lag + r, bt - tm))
        mend = np.where(dp > 0, bt + lag - r, np.where(dp < 0, bt + lag + r + tm, bt))
        off_k = _blend_steps(t, offset[0, k], np.diff(offset[:, k]), mstart, mend)
        sig_k = _blend_steps(t, sig[0, k], np.diff(sig[:, k]), mstart, mend)
        place = hb + off_k + w * vib
        height = hover_h[k] + (press_h - hover_h[k]) * w
        tips[:, k] = _string_point(sig_k, place) + height[:, None] * np.array([0.0, 0.0, 1.0])
    tips += 0.0003 * spline_noise(rng, t, 1.0, 1.0, 3)[:, None, :] * np.array([1.0, 1.0, 0.0])
    return tips, hb


def _reach(
    base: np.ndarray, tip: np.ndarray, total: float, start: float = 0.86, width: float = 0.06
) -> np.ndarray:
    """Move ``base [F,3]`` toward ``tip`` so that the chord stays short of ``total``: by
    ``width·total·g(e/(width·total))`` for an excess ``e`` over ``start·total``, with the C2 ramp
    ``g(x) = x⁶ − 3x⁵ + 2.5x⁴`` (``g' = quintic``) continued linearly past 1."""
    d = tip - base
    c = np.linalg.norm(d, axis=-1, keepdims=True)
    w = width * total
    x = np.maximum(c - start * total, 0.0) / w
    xc = np.minimum(x, 1.0)
    g = xc**6 - 3 * xc**5 + 2.5 * xc**4 + np.maximum(x - 1.0, 0.0)
    return base + (w * g) * d / np.maximum(c, 1e-9)


def left_hand(tips: np.ndarray, hb: np.ndarray) -> dict:
    """Left hand joints (violin frame) from the fingertips and the hand base. The palm is rigid: it
    is translated along the strings with the hand base, over the upper bout in high positions, and
    toward any fingertip that would otherwise be out of reach (smoothly)."""
    x_ref = ins.stop_point(2, _L_BASE_REF)
    xh = ins.stop_point(2, hb)
    shift = xh - x_ref  # along the string (x, and the rise of the string toward the bridge)
    shift[:, 1] = 0.0
    high = quintic((0.23 - xh[:, 0]) / 0.09)[:, None]  # over the upper bout: hand comes over the body
    shift = shift + high * np.array([0.0, -0.012, 0.022])
    tip_d = {f: tips[:, k] for k, f in enumerate(sk.FINGERS)}
    pull = np.zeros_like(shift)
    for f in sk.FINGERS:  # a finger short of its target pulls the hand along
        base = _L_MCP[f] + shift
        pull += _reach(base, tip_d[f], float(sum(_FINGER_LENGTHS[f]))) - base
    shift = shift + pull
    mcp = {f: _L_MCP[f] + shift for f in sk.FINGERS}
    return _assemble_hand(
        _L_WRIST + shift, mcp, tip_d, np.array([0.0, -1.0, 0.8]), _L_THUMB_CMC + shift, _L_THUMB_TIP + shift,
        np.array([0.3, 0.2, -1.0]), np.array([0.0, 1.0, 0.0]),
    )  # fmt: skip


def right_hand(a: np.ndarray) -> dict:
    """Right hand joints in the bow frame for contact coordinate ``a [F]``: fingers flex toward the
    frog, the hand pronates toward the tip."""
    g = (a / ins.HAIR_LENGTH - 0.5)[:, None]  # -0.5 at the frog .. +0.5 at the tip
    flex = np.array([0.0, 0.004, -0.010])  # knuckles rise and move toward the player at the frog
    mcp = {f: _R_MCP[f] - g * flex for f in sk.FINGERS}
    wrist = _R_WRIST - g * np.array([0.0, 0.012, -0.012])
    hand = _assemble_hand(
        wrist, mcp, {f: np.broadcast_to(_R_TIP[f], a.shape + (3,)) for f in sk.FINGERS}, np.array([0.0, -0.6, 1.0]),
        _R_THUMB_CMC - g * flex, np.broadcast_to(_R_THUMB_TIP, a.shape + (3,)), np.array([0.6, 0.6, -0.4]),
        np.array([0.0, -0.6, -1.0]),
    )  # fmt: skip
    # Pronation about the stick (the bow x axis through the index contact).
    ang = np.deg2rad(12.0) * g[:, 0]
    R = geometry.rotation_x(ang)
    pivot = np.array([0.0, 0.0, 0.018])
    return {k: np.einsum("fij,fj->fi", R, v - pivot) + pivot for k, v in hand.items()}


def _lazy_scores():
    from violin_lightning.data import scores

    return scores


def synthesize_take(
    score: Score,
    performer: int,
    seed: int,
    fps: int = 60,
    sample_rate: int = 24000,
    n_performers: int = 6,
    audio: str = "numpy",
    styles: Sequence[PerformerStyle] | None = None,
    dtype: type = np.float32,
    plan: dict | None = None,
) -> Take:
    """Perform ``score`` as performer ``performer`` (0..n_performers−1 of :func:`performer_styles`,
    or of ``styles``) and return a :class:`Take` in world coordinates (metres; violin and bow poses
    in the world; ``performer = f"p{performer}"``, ``piece = score.name``, ``source = "synthetic"``).

    The take's MIDI is the performed score (validated, lead-in :data:`LEAD_IN_S`, rubato, double
    stops and the monophonic line as played). ``audio``: ``"numpy"`` (the NumPy violin synthesiser,
    loudness following the bow speed and force), ``"fluidsynth"`` (when installed) or ``"silent"``.
    Deterministic: the same arguments give identical arrays and audio. ``dtype`` of the motion
    arrays (float32 as on disk; float64 for analysis at high frame rates). ``plan``: a dict that
    receives the performed ``events`` and their ``fingering``. Raises ``ValueError`` for an empty or
    unplayable score (naming the piece).
    """
    if audio not in _AUDIO_BACKENDS:
        raise ValueError(f"audio must be one of {_AUDIO_BACKENDS}, got {audio!r}")
    styles = list(styles) if styles is not None else performer_styles(n_performers)
    if not 0 <= performer < len(styles):
        raise ValueError(f"performer {performer} is outside 0..{len(styles) - 1}")
    style = styles[performer]
    if not score.notes:
        raise ValueError(f"score {score.name!r} has no notes")
    try:
        scores_mod = _lazy_scores()
    except ImportError:  # pragma: no cover - scores.py ships with the package
        scores_mod = None
    if scores_mod is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=scores_mod.ScoreWarning)
            score = scores_mod.validate_score(score)
    rng = np.random.default_rng([int(seed), int(performer), 0x51A])
    ev = group_events(score)
    t_rel = ev.start - ev.start.min()
    warped = _rubato_warp(
        rng, np.concatenate([t_rel, ev.end - ev.start.min()]), style.rubato, float(ev.end.max())
    )
    E = len(ev.start)
    ev.start, ev.end = warped[:E] + LEAD_IN_S, warped[E:] + LEAD_IN_S
    fing = finger_events(ev, fps, score.name)
    if plan is not None:  # the caller wants the performance's own plan (the guide's tests)
        plan.update(events=ev, fingering=fing)
    t_end = float(ev.end[-1] + TAIL_S)
    F = int(round(t_end * fps))
    t = np.arange(F) / fps

    # --- plans in the violin frame ------------------------------------------------------------
    a, v, sigma, beta, lift, loud = bow_plan(ev, fing, style, t_end, fps, rng)
    tips, hb = finger_plan(ev, fing, style, t, rng)
    psi = inclination_of(sigma)
    skew = np.deg2rad(style.bow_skew_deg + 1.5 * spline_noise(rng, t, 0.5, 1.0)[:, 0])
    tilt = np.deg2rad(style.bow_tilt_deg + 6.0 * (0.5 - a / ins.HAIR_LENGTH))
    bow_v = ins.bow_pose(contact_of(sigma, beta), psi, a, skew, tilt, lift)  # [F,4,3] violin frame

    # --- body and violin in the world -------------------------------------------------------
    s = style.height
    body = {k: np.array(p) * s for k, p in _BODY_REST.items()}
    pelvis0 = body["pelvis"]
    noise = spline_noise(rng, t, 0.3, 1.0, 8)
    yaw = np.deg2rad(style.body_sway_deg) * noise[:, 0] + np.deg2rad(1.0) * (a / ins.HAIR_LENGTH - 0.5)
    lean_x = np.deg2rad(0.5 * style.body_sway_deg) * noise[:, 1]
    lean_y = np.deg2rad(0.5 * style.body_sway_deg) * noise[:, 2]
    shift = np.stack([0.012 * noise[:, 3], 0.006 * noise[:, 4], np.zeros(F)], -1)
    breath = 0.003 * np.sin(2 * np.pi * style.breath_rate_hz * t + rng.uniform(0, 2 * np.pi))
    R_t = geometry.rotation_z(yaw) @ geometry.rotation_y(lean_x) @ geometry.rotation_x(lean_y)
    pelvis = pelvis0 + shift
    joints = np.zeros((F, sk.J, 3))
    J = sk.JOINT_INDEX

    torso_R: dict[float, np.ndarray] = {}

    def torso(p: np.ndarray, weight: float, lift_w: float) -> np.ndarray:
        if weight not in torso_R:
            torso_R[weight] = (
                geometry.rotation_z(weight * yaw)
                @ geometry.rotation_y(weight * lean_x)
                @ geometry.rotation_x(weight * lean_y)
            )
        R = torso_R[weight]
        q = np.einsum("fij,j->fi", R, p - pelvis0) + pelvis
        q[:, 2] += lift_w * breath
        return q

    joints[:, J["pelvis"]] = pelvis
    for name, w, lw in (("spine1", 0.3, 0.0), ("spine2", 0.65, 0.5), ("spine3", 1.0, 1.0), ("neck", 1.0, 1.0),
                        ("l_clavicle", 1.0, 1.0), ("r_clavicle", 1.0, 1.0), ("l_shoulder", 1.0, 1.0),
                        ("r_shoulder", 1.0, 1.0)):  # fmt: skip
        joints[:, J[name]] = torso(body[name], w, lw)
    for side in ("l", "r"):
        hip = torso(body[f"{side}_hip"], 0.15, 0.0)
        joints[:, J[f"{side}_hip"]] = hip
        for part in ("ankle", "heel", "toe"):
            joints[:, J[f"{side}_{part}"]] = body[f"{side}_{part}"]
        joints[:, J[f"{side}_knee"]] = two_link_elbow(
            hip, joints[:, J[f"{side}_ankle"]], np.array([0.0, 1.0, 0.0]), _THIGH * s, _SHIN * s
        )
    # Violin: rigid with the chest, plus sway about the collarbone rest, a loudness swell and a
    # counter-roll toward the bow.
    yaw0, pitch0, roll0 = np.deg2rad([style.violin_yaw_deg, style.violin_pitch_deg, style.violin_roll_deg])
    scroll = np.array([-np.sin(yaw0) * np.cos(pitch0), np.cos(yaw0) * np.cos(pitch0), np.sin(pitch0)])
    Rv0 = geometry.frame_from_axes(scroll, np.array([0.0, 0.0, 1.0])) @ geometry.rotation_x(roll0)
    sw = spline_noise(rng, t, style.sway_rate_hz, np.deg2rad(style.sway_deg), 3)
    loud_s = np.log1p(loud) / np.log1p(40.0)
    swell = np.deg2rad(1.5) * _smooth(loud_s, fps, 0.6)
    counter = -0.08 * (psi - np.deg2rad(0.0))
    R_sway = (
        geometry.rotation_z(sw[:, 0])
        @ geometry.rotation_y(-(sw[:, 1] + swell))
        @ geometry.rotation_x(sw[:, 2] + counter)
    )
    Rv = R_t @ Rv0 @ R_sway
    pivot = torso(_VIOLIN_REST_WORLD * s, 1.0, 1.0) + 0.01 * style.sway_cm * spline_noise(
        rng, t, style.sway_rate_hz, 1.0, 3
    )
    tv = pivot - np.einsum("fij,j->fi", Rv, _VIOLIN_REST_LOCAL)
    violin = geometry.make_pose(Rv, tv)
    # Head on the chinrest.
    chin = geometry.points_to_world(_CHINREST_LOCAL[None], violin)[:, 0]
    R_h = R_t @ geometry.rotation_z(0.5 * sw[:, 0])
    head = chin + np.einsum("fij,j->fi", R_h, _HEAD_FROM_CHIN)
    # The neck does not stretch: the head sits toward the chinrest at the take's one neck length.
    to_head = head - joints[:, J["neck"]]
    reach = np.linalg.norm(to_head, axis=-1, keepdims=True)
    joints[:, J["head"]] = joints[:, J["neck"]] + np.median(reach) * to_head / reach
    joints[:, J["head_top"]] = joints[:, J["head"]] + np.einsum("fij,j->fi", R_h, 0.15 * _HEAD_TOP_DIR)

    # --- hands and arms ------------------------------------------------------------------------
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
    up = np.array([0.0, 0.0, 1.0])
    l_pole = np.einsum("fij,j->fi", R_t, np.array([0.35, -0.25, -1.0]))
    r_pole = (
        np.einsum("fij,j->fi", R_t, np.array([0.9, -0.6, -0.6]))
        + (style.elbow_raise * 1.6 * np.sin(psi))[:, None] * up
    )
    # The right shoulder protracts (turns forward about the clavicle) when the bow hand reaches far.
    cl, sh = joints[:, J["r_clavicle"]], joints[:, J["r_shoulder"]]
    arm = (_UPPER_ARM + _FOREARM) * s
    want = _reach(sh, joints[:, J["r_wrist"]], arm, start=0.78, width=0.10)
    bone = np.linalg.norm(sh - cl, axis=-1, keepdims=True)
    joints[:, J["r_shoulder"]] = cl + bone * (want - cl) / np.linalg.norm(want - cl, axis=-1, keepdims=True)
    for side, pole in (("l", l_pole), ("r", r_pole)):
        joints[:, J[f"{side}_elbow"]] = two_link_elbow(
            joints[:, J[f"{side}_shoulder"]],
            joints[:, J[f"{side}_wrist"]],
            pole,
            _UPPER_ARM * s,
            _FOREARM * s,
        )

    # --- the performed score, audio ---------------------------------------------------------------
    notes = []
    for e in range(E):
        for p in ev.pitches[e]:
            notes.append(
                Note(
                    int(p), float(ev.start[e]), float(ev.end[e]), int(round(ev.velocity[e])), int(ev.slur[e])
                )
            )
    performed = Score(notes, score.name, dict(score.meta))
    speed_abs = np.abs(v)
    force = np.where(speed_abs > 1e-4, ins.bow_force(speed_abs, beta), 0.0)
    if audio == "silent":
        wav = np.zeros(int(round(F / fps * sample_rate)), np.float32)
    else:
        from violin_lightning.data import audio as audio_mod

        kw = dict(duration=F / fps, bow_speed=speed_abs, bow_force=force, fps=fps, style=style)
        if audio == "numpy":
            wav = audio_mod.render_violin(performed, sample_rate, seed=int(seed), **kw)
        else:
            wav = audio_mod.render_audio(
                performed, backend="fluidsynth", sample_rate=sample_rate, seed=int(seed)
            )
            n = int(round(F / fps * sample_rate))
            wav = np.pad(wav[:n], (0, max(0, n - len(wav))))
    return Take(
        joints=joints.astype(dtype),
        violin=violin.astype(dtype),
        bow=bow_w.astype(dtype),
        audio=np.asarray(wav, np.float32),
        sample_rate=int(sample_rate),
        midi=performed.to_pretty_midi(),
        performer=f"p{performer}",
        piece=score.name,
        fps=int(fps),
        source="synthetic",
        name=f"p{performer}_{score.name}",
        extra={"seed": int(seed), "style": style.as_dict(), "slur": [n.slur for n in performed.notes]},
    )


def _smooth(x: np.ndarray, fps: int, seconds: float) -> np.ndarray:
    """Zero-phase smoothing of ``x`` by a quintic spline through its block means (C4)."""
    if len(x) < 8:
        return x
    step = max(int(seconds * fps), 2)
    idx = np.arange(0, len(x), step)
    means = np.array([x[i : i + step].mean() for i in idx])
    centres = idx + 0.5 * (np.minimum(idx + step, len(x)) - idx) - 0.5
    if len(centres) < 6:
        return np.full_like(x, x.mean())
    return make_interp_spline(centres, means, k=5)(np.arange(len(x)))


# =============================================================================================
# Datasets
# =============================================================================================

_SOURCES = ("melody", "corpus")


def _scores_for(
    source: str, n_pieces: int, piece_seconds: float, seed: int, cache_dir: Path | None
) -> list[Score]:
    scores_mod = _lazy_scores()
    if source == "melody":
        return [
            scores_mod.generate_melody(seed * 1000 + i, piece_seconds, name=f"melody_{seed:03d}_{i:03d}")
            for i in range(n_pieces)
        ]
    if source == "corpus":
        cache = cache_dir if cache_dir is not None else Path.home() / ".cache" / "violin_lightning" / "corpus"
        parts = scores_mod.corpus_scores(cache, max_parts=n_pieces, progress=False)
        return [_excerpt(p, piece_seconds) for p in parts[:n_pieces]]
    src = Path(source)
    if not src.is_dir():
        raise ValueError(
            f"source must be 'melody', 'corpus' or a directory of MIDI files; {source!r} is none of them"
        )
    files = sorted([*src.glob("*.mid"), *src.glob("*.midi")])
    if not files:
        raise ValueError(f"{src}: no .mid/.midi files")
    return [_excerpt(scores_mod.score_from_midi(f), piece_seconds) for f in files[:n_pieces]]


def _excerpt(score: Score, seconds: float) -> Score:
    """The notes of ``score`` that end within its first ``seconds`` (from its first onset)."""
    if not score.notes:
        return score
    t0 = min(n.start for n in score.notes)
    kept = [n for n in score.notes if n.end - t0 <= seconds]
    return Score(kept or score.notes[:1], score.name, dict(score.meta)).shifted(-t0)


def _make_one(job: tuple) -> str:
    score, performer, seed, out, fps, sample_rate, n_performers, overwrite, audio = job
    take = synthesize_take(
        score, performer, seed, fps=fps, sample_rate=sample_rate, n_performers=n_performers, audio=audio
    )
    return str(take.save(out, overwrite=overwrite))


def make_dataset(
    out_dir: str | Path,
    n_performers: int = 6,
    n_pieces: int = 12,
    piece_seconds: float = 30.0,
    seed: int = 0,
    source: str = "melody",
    workers: int = 1,
    fps: int = 60,
    sample_rate: int = 24000,
    overwrite: bool = False,
    audio: str = "numpy",
    cache_dir: str | Path | None = None,
) -> list[Path]:
    """Write ``n_performers × n_pieces`` synthetic takes under ``out_dir`` (one directory per take,
    ``p{performer}_{piece}``, written with :meth:`Take.save`), with a progress bar.

    ``source``: ``"melody"`` (seeded :func:`~violin_lightning.data.scores.generate_melody` pieces of
    about ``piece_seconds``), ``"corpus"`` (music21 corpus violin parts, cut to ``piece_seconds``;
    needs the ``corpus`` extra; parts are cached under ``cache_dir``) or a directory of MIDI files.
    Every performer plays every piece; take ``(performer p, piece i)`` uses seed
    ``seed·100003 + i·101 + p``. Existing takes are kept unless ``overwrite``. Returns the take
    directories, sorted.
    """
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scores = _scores_for(source, n_pieces, piece_seconds, seed, Path(cache_dir) if cache_dir else None)
    jobs, paths = [], []
    for i, score in enumerate(scores):
        for p in range(n_performers):
            path = out / f"p{p}_{score.name}"
            paths.append(path)
            if path.exists() and not overwrite:
                continue
            jobs.append(
                (
                    score,
                    p,
                    seed * 100003 + i * 101 + p,
                    path,
                    fps,
                    sample_rate,
                    n_performers,
                    overwrite,
                    audio,
                )
            )
    bar = tqdm(total=len(jobs), desc="synthetic takes", unit="take", disable=not jobs)
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for _ in pool.map(_make_one, jobs):
                bar.update()
    else:
        for job in jobs:
            _make_one(job)
            bar.update()
    bar.close()
    return sorted(paths)


def main(argv: list[str] | None = None) -> int:
    """``violin-synth``: write a synthetic dataset (see :func:`make_dataset`)."""
    ap = argparse.ArgumentParser(
        prog="violin-synth",
        description="Write a dataset of synthetic violin takes (motion, violin and bow poses, audio, MIDI): "
        "performers x pieces, seeded.",
    )
    ap.add_argument("out_dir", type=Path, help="folder to write the takes into")
    ap.add_argument("--performers", type=int, default=6, help="number of performers (default 6)")
    ap.add_argument("--pieces", type=int, default=12, help="number of pieces (default 12)")
    ap.add_argument(
        "--seconds", type=float, default=30.0, help="length of each piece in seconds (default 30)"
    )
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    ap.add_argument(
        "--source",
        default="melody",
        help="'melody' (generated), 'corpus' (music21 corpus) or a folder of MIDI files",
    )
    ap.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    ap.add_argument("--fps", type=int, default=60, help="motion frame rate (default 60)")
    ap.add_argument("--sample-rate", type=int, default=24000, help="audio sample rate (default 24000)")
    ap.add_argument("--audio", choices=_AUDIO_BACKENDS, default="numpy", help="audio backend (default numpy)")
    ap.add_argument("--cache-dir", type=Path, default=None, help="cache of extracted corpus parts")
    ap.add_argument("--overwrite", action="store_true", help="replace takes that exist")
    ap.add_argument(
        "--markers", default=None,
        help="also write each take as a marker recording (c3d, trc or c3d,trc) into OUT_DIR/recordings, "
        "for violin-import (see docs/your_own_data.md)",
    )  # fmt: skip
    ap.add_argument("--marker-noise-mm", type=float, default=1.0, help="RMS 3-D marker noise (default 1 mm)")
    ap.add_argument("--occluded", type=float, default=0.1, help="fraction of markers with occlusion gaps (default 0.1)")
    args = ap.parse_args(argv)
    from violin_lightning.errors import InputError
    from violin_lightning.validate import check_synth

    formats = tuple(f.strip().lower() for f in (args.markers or "").split(",") if f.strip())
    if args.markers is not None and (not formats or not set(formats) <= {"c3d", "trc"}):
        ap.error(f"--markers {args.markers!r}: give c3d, trc or c3d,trc")
    try:
        check_synth(args)
        paths = make_dataset(
            args.out_dir, n_performers=args.performers, n_pieces=args.pieces, piece_seconds=args.seconds,
            seed=args.seed, source=args.source, workers=args.workers, fps=args.fps, sample_rate=args.sample_rate,
            overwrite=args.overwrite, audio=args.audio, cache_dir=args.cache_dir,
        )  # fmt: skip
    except (InputError, ValueError, ImportError) as e:
        print(f"violin-synth: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(f"{len(paths)} takes in {args.out_dir}")
    if args.markers:
        from violin_lightning.data.importers.synthetic_markers import write_recordings

        rec = write_recordings(
            paths, args.out_dir / "recordings", formats, args.marker_noise_mm, args.occluded, args.seed, args.overwrite
        )
        print(f"{len(rec)} marker recordings in {args.out_dir / 'recordings'}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
