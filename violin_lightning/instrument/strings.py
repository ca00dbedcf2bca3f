"""The violin's strings: open pitches, stop positions on the fingerboard, and the body outline, all in the violin
frame V.

Violin frame (see ``docs/design.md``): origin at the centre of the bridge top, x toward the scroll,
y across the strings toward the G-string side, z out of the top plate. Metres.
"""

from __future__ import annotations

import numpy as np

#: Open strings G3 D4 A4 E5 as MIDI pitches, indexed 0..3.
OPEN_STRINGS: tuple[int, ...] = (55, 62, 69, 76)
STRING_NAMES: tuple[str, ...] = ("G", "D", "A", "E")
#: Vibrating length, bridge to nut (m).
STRING_LENGTH = 0.328
#: String spacing at the bridge and at the nut (m).
SPACING_BRIDGE = 0.0115
SPACING_NUT = 0.0055
#: Extra height of the two middle strings at the bridge (bridge arch), and string height over the
#: fingerboard at the nut (m).
ARCH_MIDDLE = 0.0015
NUT_HEIGHT = -0.020  # the nut end of the strings lies below the bridge top (fingerboard slope)
#: Bow stick length and usable hair length (m).
BOW_LENGTH = 0.75
HAIR_LENGTH = 0.65
#: Stick height above the hair at the frog and at the tip (m).
STICK_HEIGHT_FROG = 0.018
STICK_HEIGHT_TIP = 0.008


def _lateral(spacing: float) -> np.ndarray:
    # G is on +y, E on -y.
    return np.array([1.5, 0.5, -0.5, -1.5]) * spacing


def bridge_points() -> np.ndarray:
    """Where each string (G, D, A, E) leaves the bridge: ``[4, 3]``."""
    p = np.zeros((4, 3))
    p[:, 1] = _lateral(SPACING_BRIDGE)
    p[:, 2] = [0.0, ARCH_MIDDLE, ARCH_MIDDLE, 0.0]
    p[:, 2] -= ARCH_MIDDLE  # the bridge-top centre is the origin: middle strings at z=0
    return p


def nut_points() -> np.ndarray:
    """Where each string (G, D, A, E) meets the nut: ``[4, 3]``."""
    p = np.zeros((4, 3))
    p[:, 0] = STRING_LENGTH
    p[:, 1] = _lateral(SPACING_NUT)
    p[:, 2] = NUT_HEIGHT
    return p


def string_endpoints() -> tuple[np.ndarray, np.ndarray]:
    """``(bridge [4,3], nut [4,3])`` for strings G, D, A, E in the violin frame."""
    return bridge_points(), nut_points()


def stop_distance(n: np.ndarray | float) -> np.ndarray:
    """Distance from the nut of the stop for ``n`` semitones above the open string:
    ``d = L (1 − 2^(−n/12))``."""
    return STRING_LENGTH * (1.0 - np.power(2.0, -np.asarray(n, dtype=np.float64) / 12.0))


def semitones_from_distance(d: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`stop_distance`: ``n = −12 log2(1 − d/L)`` (continuous)."""
    d = np.clip(np.asarray(d, dtype=np.float64), -0.5 * STRING_LENGTH, 0.999 * STRING_LENGTH)
    return -12.0 * np.log2(1.0 - d / STRING_LENGTH)


def stop_point(string: int | np.ndarray, n: np.ndarray | float) -> np.ndarray:
    """The point on ``string`` (0..3) stopped ``n`` semitones above the open string: ``[..., 3]``."""
    B, N = string_endpoints()
    s = np.asarray(string)
    u = B[s] - N[s]
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return N[s] + stop_distance(n)[..., None] * u


# Outline of the violin body in the x-y plane of V (m), for drawing: (x, half-width) pairs from
# the lower bout (tail end, -x) to the upper bout (+x); the neck and scroll follow.
BODY_OUTLINE_X = np.array([-0.165, -0.150, -0.120, -0.080, -0.040, -0.010, 0.020, 0.050, 0.080, 0.110, 0.140, 0.170,
                           0.190])
BODY_OUTLINE_HALF_WIDTH = np.array([0.030, 0.080, 0.102, 0.100, 0.085, 0.060, 0.056, 0.070, 0.082, 0.083, 0.072, 0.045,
                                    0.020])
BODY_TOP_Z = -0.033  # the top plate lies below the bridge top (bridge height about 33 mm)
NECK_END_X = STRING_LENGTH + 0.010
SCROLL_END_X = STRING_LENGTH + 0.075
