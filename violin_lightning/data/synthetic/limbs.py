"""Chains of the body: digits curled on circular arcs, two-bone arms and legs, the reach limit of a
chain, and a hand assembled from its wrist, knuckles and fingertips."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from violin_lightning import skeleton as sk
from violin_lightning.data.synthetic.rest import FINGER_LENGTHS, THUMB_LENGTHS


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


def reach(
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


def assemble_hand(wrist, mcp, tips, finger_bulge, thumb_cmc, thumb_tip, thumb_bulge, palm_normal) -> dict:
    """Hand-local joint name -> ``[F,3]`` points (arc chains for the digits, palm markers)."""
    out = {"wrist": wrist}
    thumb = arc_chain(thumb_cmc, thumb_tip, thumb_bulge, THUMB_LENGTHS)
    for j, name in enumerate(sk.THUMB_JOINTS):
        out[f"thumb_{name}"] = thumb[:, j]
    for f in sk.FINGERS:
        chain = arc_chain(mcp[f], tips[f], finger_bulge, FINGER_LENGTHS[f])
        for j, name in enumerate(sk.FINGER_JOINTS):
            out[f"{f}_{name}"] = chain[:, j]
    pn = palm_normal / np.linalg.norm(palm_normal, axis=-1, keepdims=True)
    out["palm_index_base"] = wrist + 0.22 * (mcp["index"] - wrist) + 0.008 * pn
    out["palm_little_base"] = wrist + 0.22 * (mcp["little"] - wrist) + 0.008 * pn
    centre = 0.5 * wrist + 0.25 * (mcp["middle"] + mcp["ring"])
    out["palm_centre"] = centre + 0.012 * pn
    out["hand_back"] = centre - 0.018 * pn
    return out
