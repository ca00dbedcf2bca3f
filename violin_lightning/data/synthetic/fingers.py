"""The left hand: the finger plan (where and when each fingertip stops a string, the hand base,
vibrato) and the hand shaped around the fingertips.

:func:`~violin_lightning.instrument.plan_fingering` chooses string, hand base and finger per event.
The stopping fingertip lands on its string at ``d = L(1 − 2^(−n/12))`` from the nut, ``press_mm``
above the string along the violin z; the other fingers hover ``hover_mm`` above their nominal stops
``base + (0, 2, 4, 5)``. Landing and lifting are quintic ramps centred on the onset; a finger moves
along or across the strings only while lifted (or slides while pressed when it stops consecutive
notes). Vibrato is an oscillation of the stop (semitones), ramped in after ``vibrato_delay_s`` on
notes longer than :data:`VIBRATO_MIN_S`. A shift moves the hand base (and the arm) by a quintic
blend that ends at the onset. The fingers are circular-arc chains (the DIP flexes with the PIP).
"""

from __future__ import annotations

import numpy as np

from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.synthetic import rest
from violin_lightning.data.synthetic.events import Events
from violin_lightning.data.synthetic.limbs import assemble_hand, reach
from violin_lightning.data.synthetic.smooth import blend_steps, quintic, spline_noise
from violin_lightning.data.synthetic.style import PerformerStyle

#: Vibrato is applied to notes at least this long (s).
VIBRATO_MIN_S = 0.3
#: A gap between events at least this long is a rest in which every finger hovers (s).
REST_MIN_S = 0.03


def string_point(sigma: np.ndarray, semitone: np.ndarray) -> np.ndarray:
    """Stop point ``[...,3]`` at continuous string coordinate ``sigma`` (0 = G .. 3 = E; fractions
    lie between strings) and continuous semitone."""
    s0 = np.clip(np.floor(sigma), 0, 2).astype(np.int64)
    f = (sigma - s0)[..., None]
    return (1 - f) * ins.stop_point(s0, semitone) + f * ins.stop_point(s0 + 1, semitone)


def finger_plan(
    ev: Events, fing: ins.Fingering, style: PerformerStyle, t: np.ndarray, rng
) -> tuple[np.ndarray, np.ndarray]:
    """Left fingertips ``[F, 4, 3]`` (violin frame) and the hand base ``[F]`` (semitones)."""
    seg_t, seg_ev = _segments(ev)
    seg_len = np.diff(np.concatenate([seg_t, [seg_t[-1] + 1.0]]))
    hb = _hand_base(fing, seg_t, seg_ev, seg_len, t)
    pressed, offset, sig = _finger_targets(fing, seg_ev)
    vib = _vibrato(ev, fing, style, t, rng)
    tips = np.zeros((len(t), 4, 3))
    for k in range(4):
        tips[:, k] = _fingertip(k, pressed[:, k], offset[:, k], sig[:, k], seg_t, seg_len, hb, vib, style, t)
    tips += 0.0003 * spline_noise(rng, t, 1.0, 1.0, 3)[:, None, :] * np.array([1.0, 1.0, 0.0])
    return tips, hb


def _segments(ev: Events) -> tuple[np.ndarray, np.ndarray]:
    """Segment starts ``[S]`` (s) and the event each plays ``[S]``: the events, and rests (gaps of
    :data:`REST_MIN_S` or more, event -1) in which every finger hovers."""
    E = len(ev.start)
    seg_t, seg_ev = [], []
    for e in range(E):
        seg_t.append(ev.start[e])
        seg_ev.append(e)
        nxt = ev.start[e + 1] if e + 1 < E else np.inf
        if nxt - ev.end[e] >= REST_MIN_S:
            seg_t.append(ev.end[e])
            seg_ev.append(-1)
    return np.array(seg_t), np.array(seg_ev)


def _hand_base(
    fing: ins.Fingering, seg_t: np.ndarray, seg_ev: np.ndarray, seg_len: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """The hand base ``[F]`` (semitones) per frame: each segment's (rests keep the previous base),
    blended to end at the onset."""
    base_s = np.empty(len(seg_t))
    cur = float(fing.base[0])
    for i in range(len(seg_t)):
        if seg_ev[i] >= 0:
            cur = float(fing.base[seg_ev[i]])
        base_s[i] = cur
    ts = np.minimum(0.08, 0.5 * seg_len[:-1])
    return blend_steps(t, base_s[0], np.diff(base_s), seg_t[1:] - ts, seg_t[1:])


def _finger_targets(fing: ins.Fingering, seg_ev: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment and finger ``[S, 4]``: pressed (1) or hovering (0), the offset from the hand base
    (semitones) and the string coordinate (a hovering finger follows the string played)."""
    S = len(seg_ev)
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
    return pressed, offset, sig


def _vibrato(ev: Events, fing: ins.Fingering, style: PerformerStyle, t: np.ndarray, rng) -> np.ndarray:
    """Vibrato ``[F]`` (semitones) on long stopped notes: ramped in after the delay, out before the end."""
    dur = ev.end - ev.start
    vib = np.zeros_like(t)
    phase_rate = 2 * np.pi * style.vibrato_rate_hz
    rate_wobble = 1.0 + 0.03 * spline_noise(rng, t, 0.5, 1.0)[:, 0]
    phase = np.cumsum(phase_rate * rate_wobble) * (t[1] - t[0] if len(t) > 1 else 0.0) + rng.uniform(
        0, 2 * np.pi
    )
    for e in range(len(ev.start)):
        if dur[e] < VIBRATO_MIN_S or (fing.finger[e] <= 0).all():
            continue
        on, off = ev.start[e], ev.end[e]
        d0 = on + style.vibrato_delay_s
        env = quintic((t - d0) / 0.2) * quintic((off - 0.1 - t) / 0.1)
        vib += style.vibrato_width_semitones * env * np.sin(phase)
    return vib


def _fingertip(k, pressed, offset, sig, seg_t, seg_len, hb, vib, style: PerformerStyle, t) -> np.ndarray:
    """Fingertip ``k`` ``[F, 3]`` (violin frame) from its per-segment targets ``[S]``."""
    press_h = style.press_mm / 1000.0
    hover_h = style.hover_mm / 1000.0 + np.array([0.0, 0.002, 0.001, -0.001])
    # Landing/lifting: quintic ramps about the segment boundary; the new finger lands a little
    # before the old one lifts (both are briefly down; the one nearer the bridge sounds).
    r = np.minimum(0.02, 0.25 * np.minimum(seg_len[:-1], seg_len[1:]))
    bt = seg_t[1:]
    dp = np.diff(pressed)
    lag = np.where(dp > 0, -0.5 * r, 0.5 * r)
    w = blend_steps(t, pressed[0], dp, bt + lag - r, bt + lag + r)
    # Moves: while lifted (before a landing, after a lift) or sliding while pressed.
    tm = np.minimum(0.05, 0.4 * np.minimum(seg_len[:-1], seg_len[1:]))
    mstart = np.where(dp > 0, bt + lag - r - tm, np.where(dp < 0, bt + lag + r, bt - tm))
    mend = np.where(dp > 0, bt + lag - r, np.where(dp < 0, bt + lag + r + tm, bt))
    off_k = blend_steps(t, offset[0], np.diff(offset), mstart, mend)
    sig_k = blend_steps(t, sig[0], np.diff(sig), mstart, mend)
    place = hb + off_k + w * vib
    height = hover_h[k] + (press_h - hover_h[k]) * w
    return string_point(sig_k, place) + height[:, None] * np.array([0.0, 0.0, 1.0])


def left_hand(tips: np.ndarray, hb: np.ndarray) -> dict:
    """Left hand joints (violin frame) from the fingertips and the hand base. The palm is rigid: it
    is translated along the strings with the hand base, over the upper bout in high positions, and
    toward any fingertip that would otherwise be out of reach (smoothly)."""
    x_ref = ins.stop_point(2, rest.L_BASE_REF)
    xh = ins.stop_point(2, hb)
    shift = xh - x_ref  # along the string (x, and the rise of the string toward the bridge)
    shift[:, 1] = 0.0
    high = quintic((0.23 - xh[:, 0]) / 0.09)[:, None]  # over the upper bout: hand comes over the body
    shift = shift + high * np.array([0.0, -0.012, 0.022])
    tip_d = {f: tips[:, k] for k, f in enumerate(sk.FINGERS)}
    pull = np.zeros_like(shift)
    for f in sk.FINGERS:  # a finger short of its target pulls the hand along
        base = rest.L_MCP[f] + shift
        pull += reach(base, tip_d[f], float(sum(rest.FINGER_LENGTHS[f]))) - base
    shift = shift + pull
    mcp = {f: rest.L_MCP[f] + shift for f in sk.FINGERS}
    return assemble_hand(
        rest.L_WRIST + shift, mcp, tip_d, rest.L_FINGER_BULGE, rest.L_THUMB_CMC + shift, rest.L_THUMB_TIP + shift,
        rest.L_THUMB_BULGE, rest.L_PALM_NORMAL,
    )  # fmt: skip
