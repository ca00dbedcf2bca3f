"""Bowing: the bow plan (strokes, speed, contact point on the hair, string, bow-bridge distance, lift)
and the right hand on the frog.

Strokes are single events or slur groups (``Note.slur``); their direction alternates. Per event the
dynamics map gives speed and bow-bridge distance (:func:`~violin_lightning.instrument.bowing_for_velocity`),
scaled by the performer's bow usage; a stroke's hair is budgeted (``∫v dt`` within the hair left in its
direction, with one-stroke look ahead) and, when the speed is scaled, the contact point moves so that
the loudness ``|v|/beta`` is kept. Speed is zero at each reversal (the onset) with quintic attack and
release ramps (acceleration about :data:`MAX_ACCEL`), a repeated pitch inside a slur gets a portato
stop. The string is a continuous coordinate blended by a quintic crossing that ends just after the
onset; it sets both the contact point and the inclination. In rests of :data:`RETAKE_MIN_S` or more
the bow lifts and is carried back toward the middle of the hair. The right hand is rigid in the bow
frame at the frog (flexing a little toward the frog, pronating toward the tip).
"""

from __future__ import annotations

import numpy as np

from violin_lightning import geometry
from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.synthetic import rest
from violin_lightning.data.synthetic.events import Events
from violin_lightning.data.synthetic.limbs import assemble_hand
from violin_lightning.data.synthetic.smooth import blend_steps, quintic, spline_noise
from violin_lightning.data.synthetic.style import PerformerStyle

#: Consecutive notes of one slur group stay in one stroke when the gap between them is shorter (s).
SLUR_GAP_S = 0.05
#: Rests at least this long lift the bow and carry it back toward the middle of the hair (s).
RETAKE_MIN_S = 0.25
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


def contact_of(sigma: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """The bow's contact point ``[..., 3]`` (violin frame) at string coordinate ``sigma`` (0 = G .. 3 = E;
    fractions lie between strings) and ``beta`` metres from the bridge along the string."""
    B, _ = ins.string_endpoints()
    u = ins.string_directions()
    s0 = np.clip(np.floor(sigma), 0, 2).astype(np.int64)
    f = (sigma - s0)[..., None]
    Bs = (1 - f) * B[s0] + f * B[s0 + 1]
    us = (1 - f) * u[s0] + f * u[s0 + 1]
    return Bs + beta[..., None] * us


def inclination_of(sigma: np.ndarray) -> np.ndarray:
    """The bow's inclination (radians) at string coordinate ``sigma``."""
    return np.deg2rad(np.interp(sigma, [0, 1, 2, 3], ins.STRING_INCLINATION_DEG))


def bow_plan(ev: Events, fing: ins.Fingering, style: PerformerStyle, t_end: float, fps: int, rng):
    """The bow: per frame contact coordinate ``a``, signed speed, string coordinate, beta, lift and
    loudness. Planned on a grid :data:`OVERSAMPLE` times finer than the frames. The plan has no
    randomness: ``rng`` is accepted and not drawn from."""
    tf = np.arange(int(round(t_end * fps)) * OVERSAMPLE) / (fps * OVERSAMPLE)
    sigma_e = fing.string + np.where(fing.strings[:, 1] >= 0, 0.5, 0.0)
    v_dyn, beta_dyn = ins.bowing_for_velocity(ev.velocity)
    v_e = style.bow_usage * v_dyn
    beta_e = np.clip(style.bow_usage * beta_dyn, *ins.BETA_LIMITS)
    strokes = _strokes(ev, v_e, tf)
    lengths = np.array(
        [np.trapezoid(s[3], dx=1.0 / (fps * OVERSAMPLE)) if len(s[3]) > 1 else 0.0 for s in strokes]
    )
    speed, direction, speed_scale, retakes, lifts = _budget_hair(ev, strokes, lengths, len(tf))
    signed = speed * direction
    a = _contact_coordinate(signed, tf, _start_position(lengths[0]), retakes, fps)
    # Speed scale trades for contact point (keep |v|/beta): beta' = beta·f.
    beta_e = np.clip(beta_e * speed_scale, *ins.BETA_LIMITS)
    sigma = _string_coordinate(ev, sigma_e, tf)
    beta = _bridge_distance(ev, beta_e, tf)
    loud = np.where(speed > 0, ins.bow_loudness(speed, beta), 0.0)
    lift = _lift(ev, lifts, tf)
    sl = slice(None, None, OVERSAMPLE)
    return a[sl], signed[sl], sigma[sl], beta[sl], lift[sl], loud[sl]


def _strokes(ev: Events, v_e: np.ndarray, tf: np.ndarray) -> list[tuple[np.ndarray, int, int, np.ndarray]]:
    """The strokes ``(events, i0, i1, speed profile [i1 - i0])`` on the grid ``tf``: single events or
    slur groups; the speed is each event's, blended around interior onsets, with attack and release
    ramps and portato stops."""
    E = len(ev.start)
    dur = ev.end - ev.start
    join = np.zeros(E, bool)
    join[1:] = (ev.slur[1:] >= 0) & (ev.slur[1:] == ev.slur[:-1]) & (ev.start[1:] - ev.end[:-1] < SLUR_GAP_S)
    stroke_of = np.cumsum(~join) - 1
    strokes = []
    for j in range(int(stroke_of[-1]) + 1):
        idx = np.flatnonzero(stroke_of == j)
        t0, t1 = ev.start[idx[0]], ev.end[idx[-1]]
        i0, i1 = np.searchsorted(tf, [t0, t1])
        tt = tf[i0:i1]
        # Per-event speed inside the stroke, blended around interior onsets.
        ons = ev.start[idx[1:]]
        rb = np.minimum(0.02, 0.3 * np.minimum(dur[idx[1:]], dur[idx[:-1]]))
        vv = blend_steps(tt, v_e[idx[0]], np.diff(v_e[idx]), ons - rb, ons + rb)
        strokes.append((idx, i0, i1, vv * _stroke_envelope(ev, idx, v_e, tt, t0, t1)))
    return strokes


def _stroke_envelope(ev: Events, idx: np.ndarray, v_e: np.ndarray, tt: np.ndarray, t0: float, t1: float):
    """The speed envelope of one stroke over ``tt``: quintic attack and release ramps (about
    :data:`MAX_ACCEL`), times a stop of :data:`PORTATO_STOP_S` before a repeated pitch inside the slur."""
    dur = ev.end - ev.start
    ra = float(np.clip(1.875 * v_e[idx[0]] / MAX_ACCEL, 0.03, 0.06))
    ra = min(ra, 0.4 * dur[idx[0]])
    rr = float(np.clip(1.875 * v_e[idx[-1]] / MAX_ACCEL, 0.03, 0.06))
    rr = min(rr, 0.4 * dur[idx[-1]])
    env = quintic((tt - t0) / ra) * quintic((t1 - tt) / rr)
    for k in range(1, len(idx)):
        if ev.pitches[idx[k]] == ev.pitches[idx[k - 1]]:
            on = ev.start[idx[k]]
            r = min(0.04, 0.3 * dur[idx[k]], 0.3 * dur[idx[k - 1]])
            p = min(PORTATO_STOP_S, 0.3 * dur[idx[k - 1]])
            env = env * (1.0 - quintic((tt - (on - p - r)) / r) + quintic((tt - on) / r))
    return env


def _start_position(length: float) -> float:
    """Where on the hair a stroke of ``length`` starts so that it is centred on the usable hair."""
    return float(
        np.clip(0.5 * (HAIR_MIN + HAIR_MAX) - 0.5 * min(length, HAIR_MAX - HAIR_MIN), HAIR_MIN, HAIR_MAX)
    )


def _budget_hair(ev: Events, strokes: list, lengths: np.ndarray, n: int):
    """Fit each stroke into the hair left in its direction, with one-stroke look-ahead, and plan the
    retakes in long rests. Returns the speed ``[n]``, direction ``[n]`` (±1) and per-event speed scale
    ``[E]`` on the grid, the retakes ``[((start, end), (from, to))]`` and the lifts
    ``(deltas, starts, ends)`` of the retakes."""
    speed, direction, speed_scale = np.zeros(n), np.zeros(n), np.ones(len(ev.start))
    retakes, lifts = [], ([], [], [])
    pos = HAIR_MIN + 0.1
    d = 1.0
    for j, (idx, i0, i1, prof) in enumerate(strokes):
        if j > 0:
            d = -d
            prev_end = ev.end[strokes[j - 1][0][-1]]
            if ev.start[idx[0]] - prev_end >= RETAKE_MIN_S:
                pos = _retake(pos, d, lengths[j], prev_end, ev.start[idx[0]], retakes, lifts)
        else:
            pos = _start_position(lengths[0])
        avail = (HAIR_MAX - pos) if d > 0 else (pos - HAIR_MIN)
        opp = (pos - HAIR_MIN) if d > 0 else (HAIR_MAX - pos)
        L = lengths[j]
        upper = 0.97 * avail
        lower = 0.0
        if j + 1 < len(strokes):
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
    return speed, direction, speed_scale, retakes, lifts


def _retake(pos: float, d: float, length: float, prev_end: float, start: float, retakes: list, lifts: tuple):
    """A retake in the rest from ``prev_end`` to ``start`` (s): the bow lifts and is carried from
    ``pos`` to where the next stroke (``length``, direction ``d``) is centred on the hair. Appends to
    ``retakes`` and ``lifts``; returns the new position."""
    want = 0.5 * (HAIR_MIN + HAIR_MAX) - d * 0.5 * min(length, HAIR_MAX - HAIR_MIN)
    want = float(np.clip(want, HAIR_MIN, HAIR_MAX))
    retakes.append(((prev_end + 0.05, start - 0.07), (pos, want)))
    deltas, starts, ends = lifts
    deltas += [LIFT, -LIFT]
    starts += [prev_end + 0.01, start - 0.10]
    ends += [prev_end + 0.07, start - 0.03]
    return want


def _contact_coordinate(signed: np.ndarray, tf: np.ndarray, a0: float, retakes: list, fps: int) -> np.ndarray:
    """The contact coordinate on the hair: the integral of the signed speed from ``a0``, plus the
    retakes (moves in the air) as quintic blends."""
    a = np.concatenate([[0.0], np.cumsum(0.5 * (signed[1:] + signed[:-1]))]) / (fps * OVERSAMPLE)
    if not retakes:
        return a + a0
    # Each retake moves the bow from where it is to the wanted place; the integral of the speed
    # is unchanged in rests, so the jump is (want − current) at that time.
    deltas, st, en = [], [], []
    offset = a0
    for (ts, te), (_frm, want) in retakes:
        cur = offset + np.interp(ts, tf, a)
        deltas.append(want - cur)
        st.append(ts)
        en.append(max(te, ts + 0.02))
        offset += want - cur
    return a + blend_steps(tf, a0, deltas, st, en)


def _string_coordinate(ev: Events, sigma_e: np.ndarray, tf: np.ndarray) -> np.ndarray:
    """The string coordinate on the grid: crossing blends ending just after the onset (in rests:
    inside the rest)."""
    dur = ev.end - ev.start
    starts, ends = [], []
    for e in range(1, len(ev.start)):
        on = ev.start[e]
        gap = on - ev.end[e - 1]
        if gap >= RETAKE_MIN_S:
            starts.append(ev.end[e - 1] + 0.08)
            ends.append(on - 0.12)
        else:
            tb = min(0.06, 0.5 * dur[e - 1] + gap, 0.5 * dur[e])
            starts.append(on - 0.75 * tb)
            ends.append(on + 0.25 * tb)
    return blend_steps(tf, sigma_e[0], np.diff(sigma_e), starts, ends)


def _bridge_distance(ev: Events, beta_e: np.ndarray, tf: np.ndarray) -> np.ndarray:
    """The bow-bridge distance on the grid: each event's, blended about its onset (in rests: inside
    the rest)."""
    E = len(ev.start)
    bstart = [
        ev.start[e] - 0.03 if ev.start[e] - ev.end[e - 1] < RETAKE_MIN_S else ev.end[e - 1] + 0.08
        for e in range(1, E)
    ]
    bend = [
        ev.start[e] + 0.03 if ev.start[e] - ev.end[e - 1] < RETAKE_MIN_S else ev.start[e] - 0.12
        for e in range(1, E)
    ]
    return blend_steps(tf, beta_e[0], np.diff(beta_e), bstart, bend)


def _lift(ev: Events, lifts: tuple, tf: np.ndarray) -> np.ndarray:
    """The bow's lift off the string on the grid: before the first note and after the last, and in
    the retakes ``lifts``."""
    first, last = ev.start[0], ev.end[-1]
    deltas, starts, ends = lifts
    deltas = [-LIFT, *deltas, LIFT]
    starts = [first - 0.10, *starts, last + 0.02]
    ends = [first - 0.03, *ends, last + 0.08]
    return blend_steps(tf, LIFT, deltas, starts, ends)


def bow_in_violin(
    a: np.ndarray, sigma: np.ndarray, beta: np.ndarray, lift: np.ndarray, style: PerformerStyle, t, rng
) -> np.ndarray:
    """The bow pose ``[F, 4, 3]`` in the violin frame from the plan: the string's inclination, the
    performer's skew (with a slow wander) and the stick tilted toward the scroll, more at the frog."""
    skew = np.deg2rad(style.bow_skew_deg + 1.5 * spline_noise(rng, t, 0.5, 1.0)[:, 0])
    tilt = np.deg2rad(style.bow_tilt_deg + 6.0 * (0.5 - a / ins.HAIR_LENGTH))
    return ins.bow_pose(contact_of(sigma, beta), inclination_of(sigma), a, skew, tilt, lift)


def right_hand(a: np.ndarray) -> dict:
    """Right hand joints in the bow frame for contact coordinate ``a [F]``: fingers flex toward the
    frog, the hand pronates toward the tip."""
    g = (a / ins.HAIR_LENGTH - 0.5)[:, None]  # -0.5 at the frog .. +0.5 at the tip
    flex = np.array([0.0, 0.004, -0.010])  # knuckles rise and move toward the player at the frog
    mcp = {f: rest.R_MCP[f] - g * flex for f in sk.FINGERS}
    wrist = rest.R_WRIST - g * np.array([0.0, 0.012, -0.012])
    hand = assemble_hand(
        wrist, mcp, {f: np.broadcast_to(rest.R_TIP[f], a.shape + (3,)) for f in sk.FINGERS}, rest.R_FINGER_BULGE,
        rest.R_THUMB_CMC - g * flex, np.broadcast_to(rest.R_THUMB_TIP, a.shape + (3,)), rest.R_THUMB_BULGE,
        rest.R_PALM_NORMAL,
    )  # fmt: skip
    # Pronation about the stick (the bow x axis through the index contact).
    ang = np.deg2rad(12.0) * g[:, 0]
    R = geometry.rotation_x(ang)
    pivot = np.array([0.0, 0.0, 0.018])
    return {k: np.einsum("fij,fj->fi", R, v - pivot) + pivot for k, v in hand.items()}
