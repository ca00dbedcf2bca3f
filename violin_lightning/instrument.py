"""The violin itself: strings, stop positions and bow geometry, all in the violin frame V.

Violin frame (see ``docs/design.md``): origin at the centre of the bridge top, x toward the scroll,
y across the strings toward the G-string side, z out of the top plate. Metres.

Bow frame: origin at the hair at the frog, x along the hair toward the tip, z toward the stick.
"""

from __future__ import annotations

from dataclasses import dataclass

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
BODY_OUTLINE_X = np.array([-0.165, -0.150, -0.120, -0.080, -0.040, -0.010, 0.020, 0.050, 0.080, 0.110, 0.140, 0.170, 0.190])
BODY_OUTLINE_HALF_WIDTH = np.array([0.030, 0.080, 0.102, 0.100, 0.085, 0.060, 0.056, 0.070, 0.082, 0.083, 0.072, 0.045, 0.020])
BODY_TOP_Z = -0.033  # the top plate lies below the bridge top (bridge height about 33 mm)
NECK_END_X = STRING_LENGTH + 0.010
SCROLL_END_X = STRING_LENGTH + 0.075


# =============================================================================================
# Fingering: string, hand position and finger for each note (Viterbi)
# =============================================================================================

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
    pitches: list[tuple[int, ...]],
    durations: np.ndarray | None = None,
    slurred: np.ndarray | None = None,
    costs: FingeringCosts = FingeringCosts(),
) -> Fingering:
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
            raise ValueError(f"event {e}: pitches {ps} cannot be played on the violin (strings G3..E5, stops <= {MAX_STOP})")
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


# =============================================================================================
# Bow geometry
# =============================================================================================

#: Bow inclination psi per string G, D, A, E (degrees). psi is the tilt of the hair about the violin
#: x axis, positive when the tip side (+y, toward G) is lower than the frog: the hair direction is
#: ``b = (0, cos psi, −sin psi)``, i.e. the bow is rotated by ``R_x(−psi)``. The hair then clears
#: the neighbouring strings over the bridge's arch.
STRING_INCLINATION_DEG: tuple[float, ...] = (19.5, 6.5, -6.5, -19.5)
#: Double stops (G+D, D+A, A+E) sit at the midpoints.
DOUBLE_STOP_INCLINATION_DEG: tuple[float, ...] = (13.0, 0.0, -13.0)
#: Half-width of the inclination window of a double stop (degrees).
DOUBLE_STOP_WINDOW_DEG = 2.5
#: Bow-bridge distance range (m) and bow speeds (m/s) of the dynamics map.
BETA_MIN, BETA_MAX = 0.015, 0.050
BETA_LIMITS = (0.008, 0.070)
SPEED_LO, SPEED_HI = 0.08, 0.60
#: Force scale of ``F = sqrt(F_min F_max) = FORCE_SCALE · v / beta^1.5`` (N).
FORCE_SCALE = 0.006


def string_directions() -> np.ndarray:
    """Unit vectors ``[4, 3]`` along each string from the bridge toward the nut."""
    B, N = string_endpoints()
    u = N - B
    return u / np.linalg.norm(u, axis=-1, keepdims=True)


def contact_point(string: np.ndarray | int, beta: np.ndarray | float) -> np.ndarray:
    """The point ``[..., 3]`` on ``string`` at bow-bridge distance ``beta`` (m): ``B_s + beta·u_s``."""
    B, _ = string_endpoints()
    s = np.asarray(string)
    return B[s] + np.asarray(beta, dtype=np.float64)[..., None] * string_directions()[s]


def hair_direction(psi: np.ndarray | float, skew: np.ndarray | float = 0.0) -> np.ndarray:
    """Unit hair direction ``[..., 3]`` (frog to tip) for inclination ``psi`` and skew (radians;
    skew turns the hair toward the scroll, away from parallel to the bridge)."""
    psi = np.asarray(psi, dtype=np.float64)
    skew = np.broadcast_to(np.asarray(skew, dtype=np.float64), psi.shape)
    c = np.cos(skew)
    return np.stack([np.sin(skew), c * np.cos(psi), -c * np.sin(psi)], -1)


def bow_pose(
    contact: np.ndarray,
    psi: np.ndarray | float,
    a: np.ndarray | float,
    skew: np.ndarray | float = 0.0,
    tilt: np.ndarray | float = 0.0,
    lift: np.ndarray | float = 0.0,
) -> np.ndarray:
    """The bow pose ``[..., 4, 3]`` in the violin frame: the hair line passes through ``contact``
    ``[..., 3]`` (raised by ``lift`` m along the bow's z) at ``a`` m from the frog, inclined by
    ``psi``, skewed by ``skew`` and with the stick tilted by ``tilt`` toward the scroll (radians).
    Bow frame: origin at the hair at the frog, x toward the tip, z toward the stick."""
    psi = np.asarray(psi, dtype=np.float64)
    b = hair_direction(psi, skew)
    up = np.stack([np.zeros_like(psi), np.sin(psi), np.cos(psi)], -1)  # ⟂ b for any skew
    side = np.cross(b, up)  # toward +x (scroll) for skew = 0
    tilt = np.asarray(tilt, dtype=np.float64)[..., None]
    z = np.cos(tilt) * up + np.sin(tilt) * side
    y = np.cross(z, b)
    R = np.stack([b, y, z], -1)
    frog = np.asarray(contact) + np.asarray(lift, dtype=np.float64)[..., None] * up - np.asarray(a)[..., None] * b
    return np.concatenate([R, frog[..., None, :]], axis=-2)


def bow_inclination(R: np.ndarray) -> np.ndarray:
    """Inclination psi (radians) of bow rotations ``[..., 3, 3]`` in the violin frame:
    ``atan2(−b_z, b_y)`` of the hair direction ``b = R[:, 0]``."""
    b = np.asarray(R)[..., :, 0]
    return np.arctan2(-b[..., 2], b[..., 1])


def hair_string_geometry(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest approach of the hair line (through the frog ``t [F,3]`` along ``R[:, :, 0]``) to
    each string line. Returns ``(distance [F,4] m, a [F,4] m from the frog along the hair,
    beta [F,4] m from the bridge along the string)``."""
    B, _ = string_endpoints()
    u = string_directions()
    b = np.asarray(R)[..., :, 0]
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    w0 = np.asarray(t)[..., None, :] - B  # [F,4,3]
    bu = b @ u.T  # [F,4]
    d = (w0 * b[..., None, :]).sum(-1)  # w0·b
    e = (w0 * u).sum(-1)  # w0·u
    den = np.maximum(1.0 - bu**2, 1e-9)
    a = (bu * e - d) / den  # along the hair
    beta = (e - bu * d) / den  # along the string
    diff = w0 + a[..., None] * b[..., None, :] - beta[..., None] * u
    return np.linalg.norm(diff, axis=-1), a, beta


def _line_closest(t: np.ndarray, b: np.ndarray, B: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest approach of hair lines ``t + a·b`` to lines ``B + beta·u`` (all ``[F,3]``, unit
    directions): ``(distance, a, beta)`` each ``[F]``."""
    w0 = t - B
    bu = (b * u).sum(-1)
    d = (w0 * b).sum(-1)
    e = (w0 * u).sum(-1)
    den = np.maximum(1.0 - bu**2, 1e-9)
    a = (bu * e - d) / den
    beta = (e - bu * d) / den
    diff = w0 + a[:, None] * b - beta[:, None] * u
    return np.linalg.norm(diff, axis=-1), a, beta


# --- dynamics: velocity <-> (bow speed, bow-bridge distance, force) --------------------------


def bowing_for_velocity(velocity: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Schelleng-window dynamics: MIDI velocity 1..127 -> ``(speed m/s, beta m)`` with
    ``u = velocity/127``, ``beta = BETA_MAX − (BETA_MAX − BETA_MIN)·u`` (nearer the bridge when loud),
    ``v = SPEED_LO·(SPEED_HI/SPEED_LO)^u``."""
    u = np.clip(np.asarray(velocity, dtype=np.float64) / 127.0, 0.0, 1.0)
    return SPEED_LO * (SPEED_HI / SPEED_LO) ** u, BETA_MAX - (BETA_MAX - BETA_MIN) * u


def bow_loudness(speed: np.ndarray | float, beta: np.ndarray | float) -> np.ndarray:
    """String amplitude measure ``|v| / beta`` (1/s), which the dynamics map makes monotone in
    velocity and which the generator keeps when it trades speed for contact point."""
    return np.abs(np.asarray(speed, dtype=np.float64)) / np.maximum(np.asarray(beta, dtype=np.float64), 1e-4)


_U_TABLE = np.linspace(0.0, 1.0, 257)
_LOUD_TABLE = np.log(bow_loudness(*bowing_for_velocity(_U_TABLE * 127.0)))


def velocity_from_bowing(speed: np.ndarray | float, beta: np.ndarray | float) -> np.ndarray:
    """Inverse of the dynamics map: MIDI velocity (float, clipped to 1..127) from bow speed (m/s)
    and bow-bridge distance (m), through the loudness ``|v|/beta``."""
    ll = np.log(np.maximum(bow_loudness(speed, beta), 1e-6))
    return np.clip(127.0 * np.interp(ll, _LOUD_TABLE, _U_TABLE), 1.0, 127.0)


def bow_force(speed: np.ndarray | float, beta: np.ndarray | float) -> np.ndarray:
    """Bow force (N) in the middle of Schelleng's window, ``sqrt(F_min F_max)`` with
    ``F_min ∝ v/beta²`` and ``F_max ∝ v/beta``: ``FORCE_SCALE·|v|/beta^1.5``, clipped to 0.05..2.5 N."""
    v = np.abs(np.asarray(speed, dtype=np.float64))
    return np.clip(FORCE_SCALE * v / np.maximum(np.asarray(beta, dtype=np.float64), 1e-3) ** 1.5, 0.05, 2.5)


# =============================================================================================
# The oracle: motion -> notes, with no learning
# =============================================================================================

#: Inclinations of the seven bow states (degrees): G, G+D, D, D+A, A, A+E, E.
_STATE_DEG = np.array([19.5, 13.0, 6.5, 0.0, -6.5, -13.0, -19.5])
#: A fingertip stops a string when its distance to that string is below this fraction of the
#: distance of the third-nearest fingertip (and it is nearer to that string than to any other).
PRESS_RATIO = 0.6
#: A stopping fingertip stops every string within this factor of its distance to the nearest string
#: (a finger lying across two strings stops a fifth).
ACROSS_RATIO = 1.25
#: A fingertip farther than this from every string stops none (m).
PRESS_MAX = 0.025
#: Bow contact: the hair is within this distance (m) of the played string, above the take's floor.
CONTACT_MARGIN = 0.012
#: The take's own hair-string distance floor (its 10th percentile) counts up to this much (m).
CONTACT_FLOOR_MAX = 0.015
#: Shortest run (frames) of a bow direction or of a (string, pitch) label that makes a note.
MIN_RUN = 3


@dataclass
class OracleResult:
    """What :func:`decode` reads from motion.

    ``notes [N,4]``: (onset_s, offset_s, pitch_midi, velocity_1_127). Per frame: ``string [F]``
    (0..3 = G,D,A,E, the lower string of a double stop; −1 = bow not on a string), ``semitone [F]``
    (continuous MIDI pitch of that string: open pitch + stop semitones; NaN without contact),
    ``bow_velocity [F]`` (m/s along the hair, + = down-bow toward the tip), ``bow_position [F]``
    (contact coordinate along the hair from the frog, m), ``contact [F]``; ``double_stop [F]``,
    ``semitone_upper [F]`` (the upper string of a double stop, else NaN), ``beta [F]`` (bow-bridge
    distance, m), ``inclination [F]`` (rad), ``noise_std`` (estimated joint noise, m), ``fps``.
    """

    notes: np.ndarray
    string: np.ndarray
    semitone: np.ndarray
    bow_velocity: np.ndarray
    bow_position: np.ndarray
    contact: np.ndarray
    fps: float
    double_stop: np.ndarray | None = None
    semitone_upper: np.ndarray | None = None
    beta: np.ndarray | None = None
    inclination: np.ndarray | None = None
    noise_std: float = 0.0


def _fill_nan(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over time of NaN frames, per coordinate (edges held)."""
    if not np.isnan(x).any():
        return x
    flat = x.reshape(len(x), -1).copy()
    idx = np.arange(len(x))
    for c in range(flat.shape[1]):
        bad = np.isnan(flat[:, c])
        if bad.all():
            flat[:, c] = 0.0
        elif bad.any():
            flat[bad, c] = np.interp(idx[bad], idx[~bad], flat[~bad, c])
    return flat.reshape(x.shape)


def estimate_noise(x: np.ndarray) -> float:
    """Std (m) of white joint noise in motion ``x [F, R, 3]``, from the median absolute third
    difference over frames and coordinates (the third difference of white noise has std
    ``sqrt(20)·sigma``; smooth motion contributes little)."""
    if len(x) < 8:
        return 0.0
    d3 = np.diff(np.asarray(x, dtype=np.float64), 3, axis=0)
    return float(np.nanmedian(np.abs(d3)) / (0.6745 * np.sqrt(20.0)))


def _smoothing_window(noise: float) -> int:
    """Savitzky-Golay window (odd frames) for a noise std (m): none (1) below 0.3 mm, else 5 frames
    or more, growing by 4 frames per doubling of the noise from 2 mm (9 frames)."""
    if noise < 3e-4:
        return 1
    w = int(round(9 + 4 * np.log2(noise / 0.002)))
    return int(np.clip(w | 1, 5, 31))


def _runs_of(labels: np.ndarray) -> list[tuple[int, int]]:
    change = np.flatnonzero(np.diff(labels) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(labels)]])
    return list(zip(starts.tolist(), ends.tolist()))


def _mode_filter(labels: np.ndarray, width: int) -> np.ndarray:
    """Sliding-window mode of integer ``labels`` (odd ``width``; ties keep the centre value)."""
    if width <= 1 or len(labels) < width:
        return labels
    h = width // 2
    pad = np.concatenate([np.full(h, labels[0]), labels, np.full(h, labels[-1])])
    stack = np.stack([pad[j : j + len(labels)] for j in range(width)], 1)
    counts = (stack[:, :, None] == stack[:, None, :]).sum(-1).astype(np.float64)
    counts[:, h] += 0.5
    return stack[np.arange(len(labels)), np.argmax(counts, axis=1)]


def _clean_labels(labels: np.ndarray, min_run: int) -> np.ndarray:
    """Merge runs shorter than ``min_run`` into their longer neighbour (repeatedly)."""
    lab = labels.copy()
    for _ in range(4):
        runs = _runs_of(lab)
        if len(runs) < 2:
            break
        changed = False
        for i, (s, e) in enumerate(runs):
            if e - s < min_run:
                left = runs[i - 1] if i > 0 else None
                right = runs[i + 1] if i + 1 < len(runs) else None
                if left is None and right is None:
                    continue
                if right is None or (left is not None and left[1] - left[0] >= right[1] - right[0]):
                    lab[s:e] = lab[left[0]]
                else:
                    lab[s:e] = lab[right[0]]
                changed = True
        if not changed:
            break
    return lab


def press_height_threshold(heights: np.ndarray) -> float:
    """The take's own boundary between stopping and lifted fingertip heights (m): the two-class
    (Otsu) split of the log heights over all frames and fingers, used when the classes are well
    apart (centres more than 1.8× apart); otherwise ``inf`` (the per-frame rule alone decides)."""
    h = np.asarray(heights, dtype=np.float64)
    h = np.log(np.clip(h[np.isfinite(h)], 1e-4, PRESS_MAX * 4))
    if h.size < 8:
        return np.inf
    hs = np.sort(h)
    n = hs.size
    c = np.cumsum(hs)
    k = np.arange(1, n)
    m0 = c[:-1] / k
    m1 = (c[-1] - c[:-1]) / (n - k)
    score = k * (n - k) * (m1 - m0) ** 2
    i = int(np.argmax(score))
    if m1[i] - m0[i] < np.log(1.8):
        return np.inf
    return float(np.exp(0.5 * (m0[i] + m1[i])))


def _stopped_semitones(tips: np.ndarray) -> np.ndarray:
    """Stop semitones ``[F, 4]`` per string from fingertips ``[F, K, 3]`` (violin frame): the
    fingertips that stop a string are those near it relative to the others (see
    :data:`PRESS_RATIO`) and below the take's own stop/lift boundary
    (:func:`press_height_threshold`), and nearer to it than to any other string (within
    :data:`ACROSS_RATIO`); the one nearest the bridge
    sets the stop (continuous semitones; 0 = open)."""
    B, N = string_endpoints()
    u = -string_directions()  # nut -> bridge
    rel = tips[:, :, None, :] - N[None, None]  # [F,K,4,3]
    d = (rel * u[None, None]).sum(-1)  # along the string from the nut
    perp = rel - d[..., None] * u[None, None]
    h = np.linalg.norm(perp, axis=-1)  # [F,K,4]
    inside = (d > -0.005) & (d < 0.9 * STRING_LENGTH)
    h = np.where(inside, h, np.inf)
    hmin = np.min(h, axis=2)  # [F,K]
    # Per frame: nearer than the third-nearest fingertip (at most two fingers stop, in a double stop).
    ref = np.sort(np.where(np.isfinite(hmin), hmin, PRESS_MAX * 2), axis=1)[:, min(2, hmin.shape[1] - 1), None]
    press = (hmin < PRESS_RATIO * ref) & (hmin < PRESS_MAX) & (hmin < press_height_threshold(hmin))
    out = np.zeros((len(tips), 4))
    for s in range(4):
        # The string nearest the fingertip, or one about as near (a finger lying across two strings).
        on_s = press & (h[:, :, s] <= ACROSS_RATIO * hmin)
        ds = np.where(on_s, d[:, :, s], -np.inf).max(axis=1)
        out[:, s] = np.where(np.isfinite(ds), semitones_from_distance(np.maximum(ds, 0.0)), 0.0)
    return out


def decode(x: np.ndarray, fps: float, min_run: int = MIN_RUN) -> OracleResult:
    """Read the notes that motion plays, with no learning (the inverse of the synthetic violinist,
    usable on any motion, generated motion included).

    ``x [F, 77, 3]``: the model tensor (violin-local frame, metres; bow rotation rows 73..75 and
    frog position row 76). Steps, all relative decisions:

    1. Noise: the joint noise is estimated (:func:`estimate_noise`) and the inputs are smoothed by a
       Savitzky-Golay filter whose window grows with it; bow rotations are projected onto SO(3).
    2. String: the bow inclination psi (:func:`bow_inclination`) picks the nearest of the four
       string inclinations, or a double stop within ±:data:`DOUBLE_STOP_WINDOW_DEG` of a midpoint.
       Contact: the hair line passes within :data:`CONTACT_MARGIN` (plus three noise stds) of that
       string, above the take's own floor (its 10th percentile distance, at most
       :data:`CONTACT_FLOOR_MAX`).
    3. Bow: the contact coordinate (from the frog) and beta are where the hair line meets the
       played string (interpolated between strings by the inclination during a crossing); the
       velocity is the rate of the contact coordinate.
    4. Pitch: per string, the fingertips that stop it (:func:`_stopped_semitones`); the one nearest
       the bridge sets the stop, ``n = −12 log2(1 − d/L)``; none is the open string.
    5. Onsets: bow reversals and starts (runs of one sign of the velocity, at least ``min_run``
       frames, each started at the velocity minimum before it; a stroke is also split where the
       speed dips without reversing, :data:`DIP_RATIO`), and inside a stroke changes of the
       (string, rounded pitch) label lasting ``min_run`` frames or more (after a 5-frame mode
       filter on noisy motion). A note ends at the next
       onset or where the bow stops or leaves the string.
    6. Pitch of a note: the open pitch plus the rounded median stop over the note's central frames
       (vibrato cancels). Velocity: :func:`velocity_from_bowing` of the median speed and beta.
    """
    from violin_lightning import skeleton as sk

    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (sk.N_ROWS, 3):
        raise ValueError(f"decode expects motion [F, {sk.N_ROWS}, 3], got {x.shape}")
    F = len(x)
    if F < 4:
        nan = np.full(F, np.nan)
        return OracleResult(np.zeros((0, 4)), np.full(F, -1), nan, np.zeros(F), nan, np.zeros(F, bool), float(fps))
    xs, noise, w = _denoised(x)
    R = _project_rotations(xs[:, sk.BOW_R_ROWS, :])
    t = xs[:, sk.BOW_T_ROW, :]
    psi = bow_inclination(R)
    psi_deg = np.rad2deg(psi)
    state = _string_states(psi_deg)
    lower = state // 2
    double = state % 2 == 1
    rows_f = np.arange(F)
    upper = np.minimum(lower + double, 3)
    dist, position, beta = _hair_on_played_string(psi_deg, t, R)
    floor = min(float(np.percentile(dist, 10)), CONTACT_FLOOR_MAX)
    contact = dist < floor + CONTACT_MARGIN + 3.0 * noise
    v, a_fixed = _bow_velocity_and_travel(position, fps)
    # Pitch per string from the fingertips.
    tips = xs[:, list(sk.idx(*(f"l_{f}_tip" for f in sk.FINGERS))), :]
    stops = _stopped_semitones(tips)  # [F,4]
    open_ = np.asarray(OPEN_STRINGS, dtype=np.float64)
    semi = open_[lower] + stops[rows_f, lower]
    semi_up = np.where(double, open_[upper] + stops[rows_f, upper], np.nan)
    label = state * 10000 + np.rint(semi).astype(np.int64) * 100 + np.where(double, np.rint(np.nan_to_num(semi_up)), 0).astype(np.int64)
    notes = _segment_strokes(v, a_fixed, contact, label, noise, w, fps, min_run)
    return OracleResult(
        notes=_read_notes(notes, state, v, beta, stops, fps),
        string=np.where(contact, lower, -1),
        semitone=np.where(contact, semi, np.nan),
        bow_velocity=v,
        bow_position=np.where(contact, position, np.nan),
        contact=contact,
        fps=float(fps),
        double_stop=double & contact,
        semitone_upper=np.where(contact, semi_up, np.nan),
        beta=beta,
        inclination=psi,
        noise_std=noise,
    )


def _denoised(x: np.ndarray) -> tuple[np.ndarray, float, int]:
    """Decode's step 1: ``(xs, noise, w)``, the motion with NaN frames filled and Savitzky-Golay
    smoothed over a window of ``w`` frames that grows with the estimated joint ``noise`` (m) of the
    left hand and the bow (no smoothing when ``w < 5``)."""
    from scipy.signal import savgol_filter

    from violin_lightning import skeleton as sk

    F = len(x)
    x = _fill_nan(x)
    rows = list(sk.LEFT_HAND_ROWS) + list(sk.BOW_POSE_ROWS)
    noise = estimate_noise(x[:, rows])
    w = min(_smoothing_window(noise), (F - 1) | 1 if (F - 1) % 2 else F - 2)
    if w >= 5:
        xs = savgol_filter(x, w, 3 if w <= 7 else 2, axis=0, mode="interp")
    else:
        xs = x
    return xs, noise, w


def _project_rotations(R: np.ndarray) -> np.ndarray:
    """The nearest rotations ``[F, 3, 3]`` (SVD, determinant +1) to smoothed bow rotation rows."""
    U, _, Vt = np.linalg.svd(R)
    Dm = np.ones((len(R), 3))
    Dm[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ (Dm[:, :, None] * Vt)


def _string_states(psi_deg: np.ndarray) -> np.ndarray:
    """Per frame, the string state of the bow inclination (degrees): ``2·s`` on string ``s``,
    ``2·s + 1`` for the double stop of ``s`` and ``s + 1``, which holds only within
    ±:data:`DOUBLE_STOP_WINDOW_DEG` of its midpoint (else the nearer single string)."""
    state = np.argmin(np.abs(psi_deg[:, None] - _STATE_DEG[None]), axis=1)
    mid = state % 2 == 1
    far = np.abs(psi_deg - _STATE_DEG[state]) > DOUBLE_STOP_WINDOW_DEG
    fix = mid & far
    state[fix] = np.where(psi_deg[fix] > _STATE_DEG[state[fix]], state[fix] - 1, state[fix] + 1)
    return state


def _hair_on_played_string(psi_deg: np.ndarray, t: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dist, position, beta)`` of the hair line against the played string, a continuous string
    coordinate from the inclination (between strings during a crossing): see :func:`_line_closest`."""
    sigma = np.interp(-psi_deg, -np.asarray(STRING_INCLINATION_DEG), [0.0, 1.0, 2.0, 3.0])
    Bv, Nv = string_endpoints()
    s0 = np.clip(np.floor(sigma), 0, 2).astype(np.int64)
    fr = (sigma - s0)[:, None]
    Bs = (1 - fr) * Bv[s0] + fr * Bv[s0 + 1]
    us = (1 - fr) * Nv[s0] + fr * Nv[s0 + 1] - Bs
    us = us / np.linalg.norm(us, axis=-1, keepdims=True)
    return _line_closest(t, R[:, :, 0], Bs, us)


def _bow_velocity_and_travel(position: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(v, travel)``: the rate (m/s, + toward the tip) of the contact coordinate along the hair,
    and the distance travelled along the hair since the first frame (its integral, m)."""
    from scipy.signal import savgol_filter

    F = len(position)
    v = savgol_filter(position, 5, 2, deriv=1, mode="interp") * fps if F >= 5 else np.gradient(position) * fps
    travel = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))]) / fps
    return v, travel


def _segment_strokes(
    v: np.ndarray, travel: np.ndarray, contact: np.ndarray, label: np.ndarray, noise: float, w: int, fps: float,
    min_run: int,
) -> list[list[int]]:
    """Decode's step 5: the notes ``[onset, offset, label_start, label_end, stroke, label]`` (frames)
    of the bow strokes (runs of one sign of the velocity on the string, split at speed dips) and of
    the (string, pitch) label changes inside each stroke."""
    sig_v = noise * 1.2 * fps * np.sqrt(12.0 / (w * (w * w - 1.0))) if w >= 5 else noise * fps * 0.5
    v_thr = max(0.015, 3.0 * sig_v)
    moving = contact & (np.abs(v) > v_thr)
    sign = np.where(moving, np.sign(v), 0).astype(np.int64)
    notes = []
    runs = [(s, e) for s, e in _runs_of(sign) if sign[s] != 0]
    runs = [r for s, e in runs for r in _split_at_dips(np.abs(v), s, e, min_run)]
    runs = [(s, e) for s, e in runs if e - s >= min_run and abs(travel[e - 1] - travel[s]) > 0.004]
    eps = 0.3 * v_thr
    mode_w = 1 if w < 5 else 5
    for k, (s, e) in enumerate(runs):
        i, j = _stroke_reversals(v, contact, s, e, eps)
        # Labels are read while the bow moves; the first note starts at the reversal before the
        # run, the last ends at the stop after it. (onset frame, offset frame, label frames)
        lab = _clean_labels(_mode_filter(label[s:e], mode_w), min_run)
        segs = [[s + a0, s + a1, s + a0, s + a1, k, int(lab[a0])] for a0, a1 in _runs_of(lab)]
        segs[0][0] = i
        segs[-1][1] = j
        notes += segs
    return _tidy_run_edges(notes, min_run)


def _stroke_reversals(v: np.ndarray, contact: np.ndarray, s: int, e: int, eps: float) -> tuple[int, int]:
    """Where the moving run ``[s, e)`` of a stroke starts and stops: walked out (up to 6 frames each
    way, on the string) while the speed keeps falling, to the first frame at rest (speed ``<= eps``)."""
    i = s
    while i > 0 and contact[i - 1] and abs(v[i - 1]) < abs(v[i]) and s - i < 6:
        i -= 1
        if abs(v[i]) <= eps:
            break
    j = e
    while j < len(v) and contact[j] and abs(v[j]) < abs(v[j - 1]) and j - e < 6:
        j += 1
        if abs(v[j - 1]) <= eps:
            break
    return i, j


def _read_notes(
    notes: list[list[int]], state: np.ndarray, v: np.ndarray, beta: np.ndarray, stops: np.ndarray, fps: float
) -> np.ndarray:
    """Decode's step 6: ``[N, 4]`` (onset_s, offset_s, pitch, velocity) sorted by onset and pitch,
    each segment read over its central frames; consecutive segments of one stroke that read the same
    pitches are one note (label noise), and a double stop is two notes."""
    out = []
    for a0, a1, l0, l1, run, _ in notes:
        n = l1 - l0
        c0, c1 = l0 + int(0.2 * n), max(l0 + int(0.2 * n) + 1, l1 - int(0.2 * n))
        st = int(np.bincount(state[c0:c1]).argmax())
        lo = st // 2
        vel = float(velocity_from_bowing(np.median(np.abs(v[c0:c1])), np.median(beta[c0:c1])))
        p_lo = OPEN_STRINGS[lo] + int(np.rint(np.median(stops[c0:c1, lo])))
        p_hi = OPEN_STRINGS[lo + 1] + int(np.rint(np.median(stops[c0:c1, lo + 1]))) if st % 2 == 1 else -1
        out.append([a0 / fps, a1 / fps, p_lo, p_hi, vel, run])
    keep: list[list[float]] = []
    for r in out:
        k = keep[-1] if keep else None
        if k is not None and r[5] == k[5] and r[2] == k[2] and r[3] == k[3]:
            k[1] = r[1]
        else:
            keep.append(list(r))
    rows_out = []
    for on, off, p_lo, p_hi, vel, _ in keep:
        rows_out.append([on, off, p_lo, vel])
        if p_hi >= 0:
            rows_out.append([on, off, p_hi, vel])
    arr = np.array(rows_out, dtype=np.float64).reshape(-1, 4)
    if len(arr):
        arr = arr[np.lexsort((arr[:, 2], arr[:, 0]))]
    return arr


def _tidy_run_edges(notes: list[list[int]], min_run: int) -> list[list[int]]:
    """A stroke's short last segment that already reads the next stroke's first label (the finger
    went down just before the bow change) is dropped; a stroke's short first segment that still
    reads the previous stroke's last label (the old finger lifted just after the bow change) is
    merged into the segment after it. Notes are ``[onset, offset, label_start, label_end, run,
    label]`` (frame indices, stroke index, label)."""
    short = 2 * min_run
    out = [list(n) for n in notes]
    keep = [True] * len(out)
    for k in range(len(out) - 1):
        a, b = out[k], out[k + 1]
        if a[4] == b[4] or b[0] - a[1] > 3:
            continue
        la, lb = a[5], b[5]
        same_run_prev = k > 0 and out[k - 1][4] == a[4]
        if a[3] - a[2] < short and same_run_prev and la == lb:
            keep[k] = False
            out[k - 1][1] = a[1]
        nxt_same = k + 2 < len(out) and out[k + 2][4] == b[4]
        if b[3] - b[2] < short and nxt_same and lb == la:
            keep[k + 1] = False
            out[k + 2][0] = b[0]
    return [n for n, kp in zip(out, keep) if kp]


#: A stroke is split where the speed dips below this fraction of the peaks on both sides (a stop
#: without reversal: portato).
DIP_RATIO = 0.3


def _split_at_dips(speed: np.ndarray, s: int, e: int, min_run: int) -> list[tuple[int, int]]:
    """Split the run ``[s, e)`` at local speed minima below :data:`DIP_RATIO` of the highest speed
    on each side (searched up to 12 frames away); each part keeps at least ``min_run`` frames."""
    out = []
    start = s
    i = s + min_run
    while i < e - min_run:
        if speed[i] <= speed[i - 1] and speed[i] < speed[i + 1]:
            left = speed[max(start, i - 12) : i].max()
            right = speed[i + 1 : min(e, i + 13)].max()
            if speed[i] < DIP_RATIO * min(left, right):
                out.append((start, i))
                start = i + 1
                i = start + min_run
                continue
        i += 1
    out.append((start, e))
    return out
