"""Fingering: string, hand position and finger for each note (Viterbi over string and hand position)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from violin_lightning.instrument.strings import OPEN_STRINGS

#: Highest stop used, in semitones above the open string.
MAX_STOP = 24
#: Hand bases (the semitone under finger 1) the fingering may choose.
HAND_BASES: tuple[int, ...] = tuple(range(1, 19))
#: Nominal semitones of fingers 1..4 above the hand base (lifted fingers hover over these).
FINGER_OFFSETS: tuple[int, ...] = (0, 2, 4, 5)


def finger_for(n: np.ndarray | int, base: np.ndarray | int) -> np.ndarray:
    """Finger (0 = open string, 1..4 = index..little) that stops semitone ``n`` with the hand at
    ``base``: ``k = 1 + clamp(round((n − base)·3/5), 0, 3)``; ``n = 0`` is the open string."""
    n = np.asarray(n)
    k = 1 + np.clip(np.rint((n - np.asarray(base)) * 0.6), 0, 3).astype(np.int64)
    return np.where(n == 0, 0, k)


@dataclass(frozen=True)
class FingeringCosts:
    """Weights of the fingering cost (arbitrary units; see :func:`plan_fingering`)."""

    position: float = 0.25  # per semitone of hand base above first position, for stopped notes
    half_position: float = 0.4  # for the hand base 1 (half position)
    shift: float = 0.6  # per semitone of hand movement
    shift_fixed: float = 1.5  # for any shift
    shift_slur: float = 1.0  # extra for a shift inside a slur
    shift_fast: float = 2.0  # extra for a shift into a note shorter than ``fast_s``
    fast_s: float = 0.15
    crossing: float = 0.4  # per string crossed
    skip: float = 1.5  # extra for skipping a string
    extension: float = 1.2  # stop one semitone outside the hand frame (n − base = −1 or 6)
    open_string: float = -0.2  # negative: open strings are slightly preferred


@dataclass
class Fingering:
    """Per event (a note or a double stop): ``string [E]`` (the lower string of a double stop),
    ``strings [E, 2]``, ``semitone [E, 2]`` (stop above the open string), ``finger [E, 2]``
    (0 = open, 1..4), second column -1 for single notes; ``base [E]`` the hand base."""

    string: np.ndarray
    strings: np.ndarray
    semitone: np.ndarray
    finger: np.ndarray
    base: np.ndarray
    cost: float


def _note_options(p: int, h: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Cost of playing pitch ``p`` on string ``s`` for each hand base ``h`` (inf where impossible)
    and the finger used."""
    n = p - OPEN_STRINGS[s]
    rel = n - h
    if n == 0:
        return np.zeros(len(h)), np.zeros(len(h), np.int64)
    ok = (n > 0) & (n <= MAX_STOP) & (rel >= -1) & (rel <= 6)
    return np.where(ok, 0.0, np.inf), finger_for(np.full(len(h), n), h)


def _position_cost(h: np.ndarray, costs: FingeringCosts) -> np.ndarray:
    return costs.position * np.maximum(h - 2, 0) + costs.half_position * (h < 2)


def plan_fingering(
    pitches: list[tuple[int, ...]], durations: np.ndarray | None = None, slurred: np.ndarray | None = None,
    costs: FingeringCosts = FingeringCosts(),
) -> Fingering:  # fmt: skip
    """Choose string, hand base and finger for each event by Viterbi over states (string, base).

    ``pitches``: one tuple of 1 or 2 MIDI pitches per event (2 = a double stop, played on two
    adjacent strings in one hand frame with different fingers unless both are open).
    ``durations [E]`` (s) and ``slurred [E]`` (event joined to the previous one in a bow stroke)
    raise the cost of shifts into short or slurred notes. Cost = position·base (stopped notes) +
    shift·|Δbase| (+ fixed, slur and fast extras) + crossing·|Δstring| (+ skip) + extension +
    open-string bonus. Raises ``ValueError`` naming the event when a pitch cannot be played.
    """
    E = len(pitches)
    H = np.asarray(HAND_BASES)
    nh = len(H)
    S = 4 * nh
    st_s = np.repeat(np.arange(4), nh)
    st_h = np.tile(H, 4)
    dur = np.full(E, 1.0) if durations is None else np.asarray(durations, dtype=np.float64)
    sl = np.zeros(E, bool) if slurred is None else np.asarray(slurred, bool)
    emit = np.full((E, S), np.inf)
    fing = np.zeros((E, S, 2), np.int64)
    for e, ps in enumerate(pitches):
        ps = tuple(sorted(int(p) for p in ps))
        if len(ps) not in (1, 2):
            raise ValueError(f"event {e}: {len(ps)} simultaneous pitches {ps}; at most a double stop is playable")
        for s in range(4):
            sl_ = slice(s * nh, (s + 1) * nh)
            if len(ps) == 1:
                c, k = _note_options(ps[0], H, s)
                n = ps[0] - OPEN_STRINGS[s]
                ext = (n > 0) & (((n - H) == -1) | ((n - H) == 6))
                c = c + np.where(n > 0, _position_cost(H, costs), costs.open_string) + costs.extension * ext
                emit[e, sl_] = c
                fing[e, sl_, 0] = k
                fing[e, sl_, 1] = -1
            elif s < 3:
                c1, k1 = _note_options(ps[0], H, s)
                c2, k2 = _note_options(ps[1], H, s + 1)
                n1, n2 = ps[0] - OPEN_STRINGS[s], ps[1] - OPEN_STRINGS[s + 1]
                # One finger may stop both strings only for a fifth (the same stop), lying across them.
                same = (k1 == k2) & (k1 > 0) & (n1 != n2)
                c = c1 + c2 + np.where(same, np.inf, 0.0)
                stopped = (n1 > 0) | (n2 > 0)
                c = c + np.where(stopped, _position_cost(H, costs), 2 * costs.open_string)
                emit[e, sl_] = c
                fing[e, sl_, 0] = k1
                fing[e, sl_, 1] = k2
        if not np.isfinite(emit[e]).any():
            raise ValueError(f"event {e}: pitches {ps} cannot be played on the violin (strings G3..E5, "
                             f"stops <= {MAX_STOP})")
    dh = np.abs(st_h[:, None] - st_h[None, :]).astype(np.float64)
    ds = np.abs(st_s[:, None] - st_s[None, :]).astype(np.float64)
    shift_base = costs.shift * dh + costs.shift_fixed * (dh > 0)
    cross = costs.crossing * ds + costs.skip * (ds > 1)
    acc = emit[0].copy()
    back = np.zeros((E, S), np.int64)
    for e in range(1, E):
        m = 1.0 + (costs.shift_slur if sl[e] else 0.0) + (costs.shift_fast if dur[e] < costs.fast_s else 0.0)
        trans = shift_base * m + cross
        tot = acc[:, None] + trans
        back[e] = np.argmin(tot, axis=0)
        acc = tot[back[e], np.arange(S)] + emit[e]
    path = np.zeros(E, np.int64)
    path[-1] = int(np.argmin(acc))
    for e in range(E - 1, 0, -1):
        path[e - 1] = back[e, path[e]]
    string = st_s[path]
    base = st_h[path]
    strings = np.full((E, 2), -1, np.int64)
    semis = np.full((E, 2), -1, np.int64)
    fingers = fing[np.arange(E), path]
    for e, ps in enumerate(pitches):
        ps = sorted(int(p) for p in ps)
        for j, p in enumerate(ps):
            strings[e, j] = string[e] + j
            semis[e, j] = p - OPEN_STRINGS[string[e] + j]
    return Fingering(string, strings, semis, fingers, base, float(acc.min()))
