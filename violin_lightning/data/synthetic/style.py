"""The synthetic performers: the style parameters that tell one violinist from another."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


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


#: The range each style parameter is drawn from (the order is the order of the draws).
STYLE_RANGES: dict[str, tuple[float, float]] = {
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
    for key, (lo, hi) in STYLE_RANGES.items():
        u = (rng.permutation(n) + rng.uniform(0.15, 0.85, n)) / n
        cols[key] = lo + (hi - lo) * u
    return [PerformerStyle(name=f"p{i}", **{k: float(v[i]) for k, v in cols.items()}) for i in range(n)]


def neutral_style() -> PerformerStyle:
    """A performer in the middle of every style range (the guide's default when no performer's style
    is known)."""
    return PerformerStyle(name="neutral", **{k: 0.5 * (lo + hi) for k, (lo, hi) in STYLE_RANGES.items()})
