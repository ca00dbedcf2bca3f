"""The bow: its geometry on the strings (contact point, hair direction, inclination per string) and the dynamics
map between MIDI velocity and bow speed, bow-bridge distance and force.

Bow frame: origin at the hair at the frog, x along the hair toward the tip, z toward the stick.
"""

from __future__ import annotations

import numpy as np

from violin_lightning.instrument.strings import string_endpoints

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


def _line_closest(t: np.ndarray, b: np.ndarray, B: np.ndarray,
                  u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
