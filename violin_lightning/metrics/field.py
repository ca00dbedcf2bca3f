"""Functional forms of the measures that music-to-motion papers report (the "field" table): FID_k, FID_g,
Div_k, Div_g, the Beat Align Score in its two published variants, PFC, the foot-skating ratio, and the
violin papers' measures (L1 per part, PCK, bone-length error, bow-attack F1), and sample diversity.
Formulas, variants, frames and the quirks of the published code that we fix: ``docs/measures.md``.

Conventions:

* Inputs are model tensors ``[B, F, R >= 73, 3]`` (violin-local, metres) with an optional ``mask [B, F]``.
  A window's clip is its leading run of valid frames; a clip shorter than a measure's window is skipped
  (it does not count), and an input whose ``F`` is shorter than the window is refused with one
  ``ValueError`` line.
* The dance measures read 24 SMPL-like body joints (:data:`SMPL_JOINTS`, the mapping from our 73) in the
  **window frame** (:func:`window_frame`): the performer's pelvis frame of the clip's first frame, with
  SMPL's axes (x to the performer's left, y up the spine, z forward) and the pelvis of the first frame
  at the origin. It is fixed over the clip, so the root moves in it, as in a world frame root-centred at
  the first frame; generated motion has no world pose, so the violin-local frame stands in for it.
* Rates: the published windows are in frames at 60 fps (AIST++, Bailando) or 30 fps (SyncViolinist);
  they are kept in seconds here, so a measure reads the same at any frame rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from violin_lightning import skeleton as sk

__all__ = [
    "SMPL_JOINTS", "SMPL_NAMES", "FINGERTIPS", "PARTS", "KINETIC_DIM", "GEOMETRIC_DIM",
    "check_frames", "clip_lengths", "window_frame", "kinetic_features", "geometric_features",
    "standardise", "frechet_distance", "fid", "fid_bootstrap", "diversity",
    "motion_beats", "music_beats", "beat_align", "pfc", "foot_skating",
    "pck", "bone_length_error", "bow_attacks", "match_events", "sample_diversity",
]  # fmt: skip

#: The 24 SMPL body joints, in SMPL's order, and the joint of our 73 that stands for each. SMPL's
#: ``*_foot`` is the ball of the foot (our toe joint), ``*_collar`` our clavicle, ``*_hand`` the
#: knuckles (our middle-finger MCP).
SMPL_NAMES: tuple[str, ...] = (
    "root", "lhip", "rhip", "belly", "lknee", "rknee", "spine", "lankle", "rankle", "chest", "ltoes", "rtoes",
    "neck", "linshoulder", "rinshoulder", "head", "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist",
    "rwrist", "lhand", "rhand",
)  # fmt: skip
_OURS: tuple[str, ...] = (
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle", "spine3", "l_toe",
    "r_toe", "neck", "l_clavicle", "r_clavicle", "head", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
    "l_wrist", "r_wrist", "l_middle_mcp", "r_middle_mcp",
)  # fmt: skip
SMPL_JOINTS: tuple[int, ...] = tuple(sk.JOINT_INDEX[n] for n in _OURS)
_S = {n: i for i, n in enumerate(SMPL_NAMES)}
KINETIC_DIM = 3 * len(SMPL_JOINTS)  # 72
GEOMETRIC_DIM = 32

#: Both hands' five fingertips.
FINGERTIPS: tuple[int, ...] = tuple(sk.JOINT_INDEX[f"{s}_{d}_tip"] for s in "lr" for d in ("thumb", *sk.FINGERS))
#: The parts of the violin papers' L1 (rows of the model tensor).
PARTS: dict[str, tuple[int, ...]] = {
    "body": sk.BODY_ROWS, "right_hand": sk.RIGHT_HAND_ROWS, "left_hand": sk.LEFT_HAND_ROWS, "fingertips": FINGERTIPS,
}  # fmt: skip

#: AIST++'s kinetic sliding window (frames each side, at any rate: the averages are over displacements).
KINETIC_HALF_WINDOW = 2
#: The SMPL template's humerus length, shoulder width and hip width (metres) that scale Bailando's thresholds.
HUMERUS, SHOULDER_WIDTH, HIP_WIDTH = 0.25684, 0.39085, 0.11925
#: Beat Align: the Gaussian's sigma (3 frames at 60 fps), Bailando's smoothing of the speed (5 frames at
#: 60 fps) and FACT's half-width of a local minimum (10 frames at 60 fps), in seconds.
BEAT_SIGMA_S = 3 / 60
BAILANDO_SMOOTH_S = 5 / 60
FACT_ORDER_S = 10 / 60
GRAVITY = 9.81
#: GMD's foot skating: the foot counts as on the ground below 5 cm, skates above 0.5 m/s, over a 5-frame
#: (20 fps) moving average.
SKATE_HEIGHT_M, SKATE_SPEED_M_S, SKATE_WINDOW_S = 0.05, 0.5, 5 / 20
#: SyncViolinist's tolerance: ±3 frames at 30 fps.
ATTACK_TOLERANCE_S = 3 / 30


def _frames(seconds: float, fps: float, least: int = 1) -> int:
    return max(least, int(round(seconds * float(fps))))


def check_frames(name: str, n_frames: int, window: int) -> None:
    """Refuse, in one line, an input shorter than a measure's window."""
    if int(n_frames) < int(window):
        raise ValueError(f"{name}: clips of {int(n_frames)} frames are shorter than its window of {int(window)} frames")


def _check_motion(x: Tensor, name: str) -> Tensor:
    x = torch.as_tensor(x)
    if x.ndim != 4 or x.shape[2] < sk.J or x.shape[3] != 3:
        raise ValueError(f"{name}: expected a model tensor [B, F, {sk.N_ROWS}, 3], got shape {tuple(x.shape)}")
    return x


def clip_lengths(mask: Tensor | None, B: int, F: int) -> list[int]:
    """Each window's clip: the length of its leading run of valid frames (``F`` without a mask)."""
    if mask is None:
        return [int(F)] * int(B)
    m = torch.as_tensor(mask).bool().cpu()
    if tuple(m.shape) != (B, F):
        raise ValueError(f"mask must be [B, F] = {(B, F)}, got {tuple(m.shape)}")
    return [int(torch.cumprod(row.long(), 0).sum()) for row in m]


def window_frame(x: Tensor) -> Tensor:
    """The 24 :data:`SMPL_JOINTS` of one clip ``x [F, >=73, 3]`` in the window frame (module docstring),
    float64 ``[F, 24, 3]``: x to the performer's left, y up the spine, z forward, the first frame's pelvis at
    the origin."""
    x = torch.as_tensor(x).double()
    J = sk.JOINT_INDEX
    p0 = x[0, J["pelvis"]]
    right = torch.nn.functional.normalize(x[0, J["r_hip"]] - x[0, J["l_hip"]], dim=-1)
    up = x[0, J["spine1"]] - p0
    up = torch.nn.functional.normalize(up - (up @ right) * right, dim=-1)
    forward = torch.linalg.cross(up, right)
    axes = torch.stack([-right, up, forward], dim=1)  # columns: SMPL's x (left), y (up), z (forward)
    return (x[:, list(SMPL_JOINTS)] - p0) @ axes


# --- kinetic and geometric features ----------------------------------------------------------------


def _centred_mean(v: Tensor, half: int) -> Tensor:
    """For each index ``c`` of ``v [L, ...]``, the mean of ``v`` over ``[c - half, c + half]`` clipped to ``v``'s
    range (the window shrinks at the ends)."""
    L = v.shape[0]
    cs = torch.cat([torch.zeros_like(v[:1]), v.cumsum(0)])
    c = torch.arange(L, device=v.device)
    a = (c - half).clamp(0, L)
    b = (c + half + 1).clamp(0, L)
    n = (b - a).to(v.dtype).reshape(-1, *([1] * (v.ndim - 1)))
    return (cs[b] - cs[a]) / n


def kinetic_features(pos: Tensor, fps: float) -> Tensor:
    """AIST++'s kinetic features of one clip ``pos [F, 24, 3]`` (window frame, y up): per joint the mean
    horizontal and vertical kinetic energy (squared speed of the displacement averaged over
    ±:data:`KINETIC_HALF_WINDOW` frames, m²/s²) and the energy expenditure (norm of the averaged second
    difference, m/s²), ``[72]`` float64, joint-major. The second difference is ``(d_t − d_{t−1})/dt²``:
    AIST++'s ``v1`` misses a pair of parentheses (``p_t − p_{t−1}/dt``), which we fix."""
    pos = torch.as_tensor(pos).double()
    n = pos.shape[0]
    check_frames("kinetic features", n, 2 * KINETIC_HALF_WINDOW + 1)
    dt = 1.0 / float(fps)
    d = pos[1:] - pos[:-1]  # [n-1, 24, 3], displacement k between frames k and k+1
    v = _centred_mean(d, KINETIC_HALF_WINDOW) / dt  # centred on each displacement: frames i = 1..n-1
    ke_h = (v[..., 0] ** 2 + v[..., 2] ** 2).mean(0)
    ke_v = (v[..., 1] ** 2).mean(0)
    a = (d[1:] - d[:-1]) / dt**2  # [n-2]: second difference at frames 1..n-2
    # frame i = 1..n-1 averages the second differences at frames [i-w, i+w] ∩ [1, n-2]
    L = a.shape[0]
    cs = torch.cat([torch.zeros_like(a[:1]), a.cumsum(0)])
    i = torch.arange(1, n)
    lo = (i - KINETIC_HALF_WINDOW - 1).clamp(0, L)
    hi = (i + KINETIC_HALF_WINDOW).clamp(0, L)
    acc = (cs[hi] - cs[lo]) / (hi - lo).double()[:, None, None]
    ee = acc.norm(dim=-1).mean(0)
    return torch.stack([ke_h, ke_v, ee], dim=-1).reshape(-1)


#: Bailando's 32 geometric features, in its order: ``(relation, joints..., threshold or angle range)``.
_GEOMETRIC: tuple[tuple, ...] = (
    ("nmove", "neck", "rhip", "lhip", "rwrist", 1.8 * HUMERUS),
    ("nmove", "neck", "lhip", "rhip", "lwrist", 1.8 * HUMERUS),
    ("nplane", "chest", "neck", "neck", "rwrist", 0.2 * HUMERUS),
    ("nplane", "chest", "neck", "neck", "lwrist", 0.2 * HUMERUS),
    ("move", "belly", "chest", "chest", "rwrist", 1.8 * HUMERUS),
    ("move", "belly", "chest", "chest", "lwrist", 1.8 * HUMERUS),
    ("angle", "relbow", "rshoulder", "relbow", "rwrist", (0, 110)),
    ("angle", "lelbow", "lshoulder", "lelbow", "lwrist", (0, 110)),
    ("nplane", "lshoulder", "rshoulder", "lwrist", "rwrist", 2.5 * SHOULDER_WIDTH),
    ("move", "lwrist", "rwrist", "rwrist", "lwrist", 1.4 * HUMERUS),
    ("move", "rwrist", "root", "lwrist", "root", 1.4 * HUMERUS),
    ("move", "lwrist", "root", "rwrist", "root", 1.4 * HUMERUS),
    ("fast", "rwrist", 2.5 * HUMERUS),
    ("fast", "lwrist", 2.5 * HUMERUS),
    ("plane", "root", "lhip", "ltoes", "rankle", 0.38 * HUMERUS),
    ("plane", "root", "rhip", "rtoes", "lankle", 0.38 * HUMERUS),
    ("nplane", "zero", "y_unit", "y_min", "rankle", 1.2 * HUMERUS),
    ("nplane", "zero", "y_unit", "y_min", "lankle", 1.2 * HUMERUS),
    ("nplane", "lhip", "rhip", "lankle", "rankle", 2.1 * HIP_WIDTH),
    ("angle", "rknee", "rhip", "rknee", "rankle", (0, 110)),
    ("angle", "lknee", "lhip", "lknee", "lankle", (0, 110)),
    ("fast", "rankle", 2.5 * HUMERUS),
    ("fast", "lankle", 2.5 * HUMERUS),
    ("angle", "neck", "root", "rshoulder", "relbow", (25, 180)),
    ("angle", "neck", "root", "lshoulder", "lelbow", (25, 180)),
    ("angle", "neck", "root", "rhip", "rknee", (50, 180)),
    ("angle", "neck", "root", "lhip", "lknee", (50, 180)),
    ("plane", "rankle", "neck", "lankle", "root", 0.5 * HUMERUS),
    ("angle", "neck", "root", "zero", "y_unit", (70, 110)),
    ("nplane", "zero", "minus_y_unit", "y_min", "rwrist", -1.2 * HUMERUS),
    ("nplane", "zero", "minus_y_unit", "y_min", "lwrist", -1.2 * HUMERUS),
    ("fast", "root", 2.3 * HUMERUS),
)  # fmt: skip


def _dir_speed(p: Tensor, pp: Tensor, rel: Tensor, relp: Tensor, direction: Tensor, dt: float) -> Tensor:
    vel = (p - rel) - (pp - relp)
    return (vel * direction).sum(-1) / direction.norm(dim=-1) / dt


def geometric_features(pos: Tensor, fps: float) -> Tensor:
    """Bailando's 32 boolean geometric (Müller-style) features of one clip ``pos [F, 24, 3]`` (window frame,
    y up), each averaged over the frame pairs, ``[32]`` float64. Thresholds are multiples of the SMPL
    template's humerus length, shoulder width and hip width, in metres and m/s. Two fixes of the published
    code: velocities use the clip's frame time (Bailando's helpers assume 1/120 s whatever the rate), and
    ``move(j1, j2, j3, j4)`` is the velocity of ``j4`` relative to ``j3`` along ``j1 → j2`` (the published
    ``f_move`` passes ``j3`` as the moving joint and never reads ``j4``)."""
    pos = torch.as_tensor(pos).double()
    check_frames("geometric features", pos.shape[0], 2)
    dt = 1.0 / float(fps)
    cur, prev = pos[1:], pos[:-1]
    n = cur.shape[0]
    zeros = torch.zeros(n, 3, dtype=pos.dtype)
    y_unit = torch.tensor([0.0, 1.0, 0.0], dtype=pos.dtype).expand(n, 3)
    y_min = torch.zeros(n, 3, dtype=pos.dtype)
    y_min[:, 1] = cur[..., 1].min(dim=1).values

    specials = {"zero": zeros, "y_unit": y_unit, "minus_y_unit": -y_unit, "y_min": y_min}

    def P(j: str) -> Tensor:
        return specials[j] if j in specials else cur[:, _S[j]]

    def Q(j: str) -> Tensor:
        return prev[:, _S[j]]

    def move(j1, j2, j3, j4, thr):
        return _dir_speed(P(j4), Q(j4), P(j3), Q(j3), P(j2) - P(j1), dt) > thr

    def nmove(j1, j2, j3, j4, thr):
        normal = torch.linalg.cross(P(j3) - P(j1), P(j2) - P(j1))
        return _dir_speed(P(j4), Q(j4), P(j1), Q(j1), normal, dt) > thr

    def plane(a, b, c, p, thr):
        cross = torch.linalg.cross(P(c) - P(a), P(b) - P(a))
        return ((cross * (P(p) - P(a))).sum(-1) / cross.norm(dim=-1)) > thr

    def nplane(n1, n2, a, p, thr):
        normal = P(n2) - P(n1)
        return ((normal * (P(p) - P(a))).sum(-1) / normal.norm(dim=-1)) > thr

    def angle(j1, j2, k1, k2, rng):
        u, w = P(j2) - P(j1), P(k2) - P(k1)
        cos = ((u * w).sum(-1) / (u.norm(dim=-1) * w.norm(dim=-1))).clamp(-1.0, 1.0)
        deg = torch.rad2deg(torch.arccos(cos))
        return (deg > rng[0]) & (deg < rng[1])

    def fast(j, thr):
        return (P(j) - Q(j)).norm(dim=-1) / dt > thr

    rel = {"move": move, "nmove": nmove, "plane": plane, "nplane": nplane, "angle": angle, "fast": fast}
    return torch.stack([rel[k](*args) for k, *args in _GEOMETRIC], dim=-1).double().mean(0)


# --- FID and diversity -----------------------------------------------------------------------------


def standardise(real: np.ndarray, gen: np.ndarray, tol: float = 1e-8) -> tuple[np.ndarray, np.ndarray]:
    """Both feature sets ``[N, D]`` standardised by the real set's mean and (population) standard deviation,
    keeping only the dimensions where the real set varies (std > ``tol``): Bailando divides by ``std + 1e-10``
    there, so that one generated window's deviation on a feature the real set never changes dominates."""
    real, gen = np.asarray(real, np.float64), np.asarray(gen, np.float64)
    mu, sd = real.mean(0), real.std(0)
    keep = sd > tol
    return (real[:, keep] - mu[keep]) / sd[keep], (gen[:, keep] - mu[keep]) / sd[keep]


def frechet_distance(mu1: np.ndarray, s1: np.ndarray, mu2: np.ndarray, s2: np.ndarray) -> float:
    """``|μ1 − μ2|² + tr Σ1 + tr Σ2 − 2 tr (Σ1 Σ2)^½``, with ``tr (Σ1 Σ2)^½`` the sum of the square roots of the
    eigenvalues of the symmetric ``Σ1^½ Σ2 Σ1^½`` (float64, negative round-off eigenvalues clipped to 0): real
    and finite for singular covariances, where ``sqrtm(Σ1 Σ2)`` can turn complex or NaN (and the published code
    then adds 1e-5·I). Clipped at 0."""
    mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
    s1, s2 = np.atleast_2d(np.asarray(s1, np.float64)), np.atleast_2d(np.asarray(s2, np.float64))
    w, V = np.linalg.eigh((s1 + s1.T) / 2)
    r = (V * np.sqrt(np.clip(w, 0, None))) @ V.T
    ev = np.linalg.eigvalsh(r @ s2 @ r)
    tr = float(np.sqrt(np.clip(ev, 0, None)).sum())
    diff = mu1 - mu2
    return max(0.0, float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr))


def _fid_standardised(real: np.ndarray, gen: np.ndarray) -> float:
    return frechet_distance(gen.mean(0), np.cov(gen, rowvar=False), real.mean(0), np.cov(real, rowvar=False))


def fid(real: np.ndarray, gen: np.ndarray) -> float:
    """FID between feature sets ``[N, D]``: standardised by the real set (:func:`standardise`), then the
    Fréchet distance of their Gaussians (sample covariances). NaN with fewer than 2 windows in either."""
    if len(real) < 2 or len(gen) < 2:
        return float("nan")
    r, g = standardise(real, gen)
    return _fid_standardised(r, g) if r.shape[1] else 0.0


def fid_bootstrap(real: np.ndarray, gen: np.ndarray, n_boot: int = 200, seed: int = 0,
                  level: float = 0.95) -> tuple[float, float, float]:  # fmt: skip
    """``(FID, low, high)``: the FID and the percentile interval at ``level`` of the FIDs of ``n_boot``
    resamplings with replacement of both sets' windows (seeded), each standardised by the resampled real set."""
    value = fid(real, gen)
    if math.isnan(value):
        return value, float("nan"), float("nan")
    real, gen = np.asarray(real, np.float64), np.asarray(gen, np.float64)
    rng = np.random.default_rng(seed)
    boots = [fid(real[rng.integers(0, len(real), len(real))], gen[rng.integers(0, len(gen), len(gen))])
             for _ in range(int(n_boot))]  # fmt: skip
    q = (1.0 - level) / 2
    return value, float(np.nanquantile(boots, q)), float(np.nanquantile(boots, 1 - q))


def diversity(real: np.ndarray, gen: np.ndarray) -> float:
    """Div (Bailando): the mean Euclidean distance over all pairs of the generated set's windows, in features
    standardised by the real set. NaN with fewer than 2 windows."""
    if len(gen) < 2 or len(real) < 2:
        return float("nan")
    _, g = standardise(real, gen)
    return float(torch.pdist(torch.as_tensor(g)).mean())


# --- Beat Align ------------------------------------------------------------------------------------


def _local_minima(v: np.ndarray, order: int) -> np.ndarray:
    from scipy.signal import argrelextrema

    return argrelextrema(np.asarray(v), np.less, order=int(order))[0]


def motion_beats(pos: Tensor, fps: float, variant: str) -> np.ndarray:
    """Kinematic beats (frame indices) of one clip ``pos [F, 24, 3]``: local minima of the joints' speed.
    ``"bailando"``: the mean over joints of the forward-difference speed, Gaussian-smoothed (sigma
    :data:`BAILANDO_SMOOTH_S`), strict local minima; ``"fact"``: the sum over joints of the backward-difference
    speed (0 at frame 0), minima over ±:data:`FACT_ORDER_S`."""
    p = np.asarray(torch.as_tensor(pos).double())
    speed = np.linalg.norm(p[1:] - p[:-1], axis=-1)  # [F-1, 24]
    if variant == "bailando":
        from scipy.ndimage import gaussian_filter1d

        return _local_minima(gaussian_filter1d(speed.mean(1), BAILANDO_SMOOTH_S * float(fps)), 1)
    if variant == "fact":
        env = np.concatenate([[0.0], speed.sum(1)])
        return _local_minima(env, _frames(FACT_ORDER_S, fps))
    raise ValueError(f"beat align: variant must be 'bailando' or 'fact', got {variant!r}")


def music_beats(log_mel: np.ndarray, fps: float) -> np.ndarray:
    """Music beats (frame indices) of one clip's natural-log mel spectrogram ``[F, n_mels]`` (one row per motion
    frame): ``librosa.beat.beat_track`` on ``librosa.onset.onset_strength`` of the mel in dB (not centred:
    the mel rows are already centred on their frames)."""
    import librosa

    S = 10.0 / np.log(10.0) * np.asarray(log_mel, np.float64).T  # natural log power -> dB
    hop = 512
    env = librosa.onset.onset_strength(S=S, sr=int(round(fps * hop)), hop_length=hop, center=False)
    _, beats = librosa.beat.beat_track(onset_envelope=env, sr=int(round(fps * hop)), hop_length=hop, units="frames")
    return np.asarray(beats, dtype=np.int64)


def beat_align(music: np.ndarray, motion: np.ndarray, fps: float, variant: str) -> float:
    """Beat Align Score of one clip: ``"bailando"`` averages over the music beats ``b`` the score
    ``exp(−min_m (m − b)² / 2σ²)`` of the nearest motion beat; ``"fact"`` averages over the motion beats ``m`` that
    of the nearest music beat (σ = :data:`BEAT_SIGMA_S`, in frames at ``fps``). NaN without music beats (the clip
    does not count); 0 without motion beats (no beat is matched)."""
    music, motion = np.asarray(music, np.float64), np.asarray(motion, np.float64)
    if variant not in ("bailando", "fact"):
        raise ValueError(f"beat align: variant must be 'bailando' or 'fact', got {variant!r}")
    if music.size == 0:
        return float("nan")
    if motion.size == 0:
        return 0.0
    sigma = BEAT_SIGMA_S * float(fps)
    over, to = (music, motion) if variant == "bailando" else (motion, music)
    dist2 = ((over[:, None] - to[None, :]) ** 2).min(1)
    return float(np.exp(-dist2 / (2 * sigma**2)).mean())


# --- physical plausibility -------------------------------------------------------------------------


def pfc(pos: Tensor, fps: float) -> float:
    """Physical Foot Contact (EDGE) of one clip ``pos [F, 24, 3]`` (window frame, y up): the mean over frames of
    ``min(v_lankle, v_ltoe) · min(v_rankle, v_rtoe) · |a_root| / g``, with the feet's horizontal speeds in m/s and
    the root's acceleration (its upward part clamped at 0 from below) over g (m²/s²). EDGE divides ``a_root`` by its
    maximum over the clip, which makes a clip's score depend on its length and divides by zero for a still root;
    dividing by g fixes both (a still pose scores 0)."""
    p = torch.as_tensor(pos).double()
    check_frames("PFC", p.shape[0], 3)
    fps = float(fps)
    root_v = (p[1:, 0] - p[:-1, 0]) * fps
    root_a = (root_v[1:] - root_v[:-1]) * fps
    root_a[:, 1] = root_a[:, 1].clamp(min=0)
    a = root_a.norm(dim=-1) / GRAVITY
    feet = p[:, [_S["lankle"], _S["ltoes"], _S["rankle"], _S["rtoes"]]][..., [0, 2]]
    v = (feet[2:] - feet[1:-1]).norm(dim=-1) * fps  # [F-2, 4]
    left, right = torch.minimum(v[:, 0], v[:, 1]), torch.minimum(v[:, 2], v[:, 3])
    return float((left * right * a).mean())


def foot_skating(pos: Tensor, fps: float) -> float:
    """GMD's foot-skating ratio of one clip ``pos [F, 24, 3]`` (window frame, y up): the share of frame pairs in
    which a toe joint is within :data:`SKATE_HEIGHT_M` of the floor in both frames and moves horizontally faster
    than :data:`SKATE_SPEED_M_S`, both in that pair and in its centred :data:`SKATE_WINDOW_S` moving average. The
    floor is the clip's lowest joint. The moving average is over the frames there are (GMD's pads with zeros,
    which lowers the average at a clip's ends)."""
    p = torch.as_tensor(pos).double()
    k = _frames(SKATE_WINDOW_S, fps) | 1  # odd, centred
    check_frames("foot skating", p.shape[0], k + 1)
    feet = p[:, [_S["ltoes"], _S["rtoes"]]]  # [F, 2, 3]
    height = feet[..., 1] - p[..., 1].min()
    v = (feet[1:, :, [0, 2]] - feet[:-1, :, [0, 2]]).norm(dim=-1) * float(fps)  # [F-1, 2]
    v_avg = _centred_mean(v, k // 2)
    contact = (height[:-1] < SKATE_HEIGHT_M) & (height[1:] < SKATE_HEIGHT_M)
    skating = contact & (v > SKATE_SPEED_M_S) & (v_avg > SKATE_SPEED_M_S)
    return float(skating.any(dim=1).double().mean())


# --- the violin papers' measures -------------------------------------------------------------------


def pck(pred: Tensor, target: Tensor, alpha: float = 0.1) -> Tensor:
    """``[F]``: per frame, the share of the 73 joints within ``alpha · s`` of the ground truth, ``s`` the largest
    side of the axis-aligned bounding box of the ground truth's 73 joints in that frame (the 3-D form of TGM2B's
    ``α · max(h, w)`` of the body's box), in the model tensor's frame. Inputs ``[F, >=73, 3]``."""
    p, t = torch.as_tensor(pred)[:, : sk.J].double(), torch.as_tensor(target)[:, : sk.J].double()
    side = (t.amax(1) - t.amin(1)).amax(-1)  # [F]
    return ((p - t).norm(dim=-1) <= alpha * side[:, None]).double().mean(1)


def bone_length_error(pred: Tensor, target: Tensor) -> Tensor:
    """``[F]`` (mm): per frame, the mean over the bones of :data:`~violin_lightning.skeleton.BONES` of
    ``|L_pred − L_target|``. Inputs ``[F, >=73, 3]``."""
    p, t = torch.as_tensor(pred).double(), torch.as_tensor(target).double()
    par, ch = [b[0] for b in sk.BONES], [b[1] for b in sk.BONES]
    lp = (p[:, ch] - p[:, par]).norm(dim=-1)
    lt = (t[:, ch] - t[:, par]).norm(dim=-1)
    return 1000.0 * (lp - lt).abs().mean(1)


def bow_attacks(x: Tensor) -> list[np.ndarray]:
    """Bow attacks of one clip ``x [F, >=73, 3]`` (violin-local), per axis: the frames ``t`` at which the velocity
    of the right wrist relative to the pelvis, ``v_t = d_t − d_{t−1}``, changes sign (a zero velocity keeps the
    sign before it). Three arrays of frame indices."""
    x = torch.as_tensor(x).double()
    d = x[:, sk.JOINT_INDEX["r_wrist"]] - x[:, sk.JOINT_INDEX["pelvis"]]
    s = torch.sign(d[1:] - d[:-1]).numpy()  # [F-1, 3], velocity s[k] at frame k+1
    out = []
    for ax in range(3):
        sign, events = 0.0, []
        for k, v in enumerate(s[:, ax]):
            if v != 0:
                if sign != 0 and v != sign:
                    events.append(k + 1)
                sign = v
        out.append(np.asarray(events, dtype=np.int64))
    return out


def match_events(pred: np.ndarray, target: np.ndarray, tol: int) -> tuple[int, int, int]:
    """``(TP, FP, FN)``: each target event matched to at most one unmatched predicted event within ``±tol``
    frames, the nearest first (greedy over the target events in time order)."""
    pred = list(np.asarray(pred, np.int64))
    used = [False] * len(pred)
    tp = 0
    for t in np.asarray(target, np.int64):
        best, bi = None, -1
        for i, p in enumerate(pred):
            if not used[i] and abs(int(p) - int(t)) <= tol and (best is None or abs(int(p) - int(t)) < best):
                best, bi = abs(int(p) - int(t)), i
        if bi >= 0:
            used[bi] = True
            tp += 1
    return tp, len(pred) - tp, len(target) - tp


def sample_diversity(samples: Sequence[Tensor]) -> float:
    """Sample diversity of ``K >= 2`` samples ``[F, >=73, 3]`` for one audio window: the mean over sample pairs,
    frames and the 73 joints of the joints' Euclidean distance (metres). A deterministic regressor scores 0."""
    xs = [torch.as_tensor(s)[:, : sk.J].double() for s in samples]
    if len(xs) < 2:
        raise ValueError(f"sample diversity needs at least 2 samples of a window, got {len(xs)}")
    F = min(x.shape[0] for x in xs)
    total, n = 0.0, 0
    for i in range(len(xs)):
        for j in range(i + 1, len(xs)):
            total += float((xs[i][:F] - xs[j][:F]).norm(dim=-1).mean())
            n += 1
    return total / n
