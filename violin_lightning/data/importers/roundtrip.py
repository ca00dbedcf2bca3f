"""How far an imported take is from the take it was made from (synthetic ground truth).

:func:`compare` measures what the round trip of the importer's "Must show" asks for: joint error
where no marker a joint needs was missing, the violin's rotation and translation error, the bow's
translation error and its rotation error split into the component about the stick (the bow's x
axis) and the other two, and the oracle's note F1 of both takes against the MIDI.
"""

from __future__ import annotations

import numpy as np

from violin_lightning import instrument as ins
from violin_lightning import skeleton as sk
from violin_lightning.data.importers.marker_map import MarkerMap
from violin_lightning.data.take import Take


def rotation_vectors(R_true: np.ndarray, R_est: np.ndarray) -> np.ndarray:
    """Rotation vectors ``[F, 3]`` (radians, in the object's own frame) of ``R_trueᵀ R_est``."""
    D = np.einsum("fji,fjk->fik", R_true, R_est)
    ang = np.arccos(np.clip((np.trace(D, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    w = np.stack([D[:, 2, 1] - D[:, 1, 2], D[:, 0, 2] - D[:, 2, 0], D[:, 1, 0] - D[:, 0, 1]], -1)
    s = np.sin(ang)
    scale = np.where(s > 1e-9, ang / (2.0 * np.maximum(s, 1e-12)), 0.5)
    return w * scale[:, None]


def joint_valid_mask(mmap: MarkerMap, labels: list[str], missing: np.ndarray) -> np.ndarray:
    """``[F, 73]`` True where none of the markers a joint depends on is missing (``missing [F, M]``)."""
    col = {lab: k for k, lab in enumerate(labels)}
    out = np.ones((missing.shape[0], sk.J), bool)
    for j in sk.JOINTS:
        ks = [col[lab] for lab in mmap.joint_labels(j) if lab in col]
        if ks:
            out[:, sk.JOINT_INDEX[j]] = ~missing[:, ks].any(1)
    return out


def _stats(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    return {"mean": float(x.mean()), "p95": float(np.percentile(x, 95)), "max": float(x.max()), "n": int(x.size)}


def compare(original: Take, imported: Take, valid: np.ndarray | None = None, decode: bool = True) -> dict:
    """Errors of ``imported`` against ``original`` (same frames): millimetres and degrees.

    ``valid [F, 73]``: the joint-frames to score (default: every finite one).
    """
    F = min(original.n_frames, imported.n_frames)
    J0, J1 = original.joints[:F].astype(np.float64), imported.joints[:F].astype(np.float64)
    err = np.linalg.norm(J1 - J0, axis=-1) * 1e3
    m = np.isfinite(err) & (valid[:F] if valid is not None else True)
    groups = {
        "body": list(range(sk.N_BODY)),
        "left_hand": list(sk.LEFT_HAND_ROWS),
        "right_hand": list(sk.RIGHT_HAND_ROWS),
    }
    out = {
        "frames": F,
        "joints_mm": _stats(err[m]),
        "joints_mm_by_group": {g: float(err[:, rows][m[:, rows]].mean()) for g, rows in groups.items()},
        "joint_frames_scored": float(m.mean()),
    }
    for obj in ("violin", "bow"):
        P0 = getattr(original, obj)[:F].astype(np.float64)
        P1 = getattr(imported, obj)[:F].astype(np.float64)
        ok = np.isfinite(P1).all((1, 2))
        rv = np.degrees(rotation_vectors(P0[ok, :3], P1[ok, :3]))
        te = np.linalg.norm(P1[ok, 3] - P0[ok, 3], axis=-1) * 1e3
        out[obj] = {
            "frames_fitted": float(ok.mean()),
            "translation_mm": _stats(te),
            "rotation_deg": _stats(np.linalg.norm(rv, axis=-1)),
        }
        if obj == "bow":
            out[obj]["about_stick_deg"] = _stats(np.abs(rv[:, 0]))
            out[obj]["about_y_deg"] = _stats(np.abs(rv[:, 1]))
            out[obj]["about_z_deg"] = _stats(np.abs(rv[:, 2]))
    if decode:
        from violin_lightning.metrics.notes import note_f1

        ref = original.score.as_array()
        f0 = note_f1(ref, ins.decode(original.model_tensor()[:F].astype(np.float64), original.fps).notes)
        f1 = note_f1(ref, ins.decode(imported.model_tensor()[:F].astype(np.float64), imported.fps).notes)
        out["note_f1"] = {"original": float(f0), "imported": float(f1), "difference": float(f0 - f1)}
    return out


def format_comparison(c: dict) -> str:
    j, v, b = c["joints_mm"], c["violin"], c["bow"]
    lines = [
        f"joints (where no marker was missing, {100 * c['joint_frames_scored']:.1f}% of joint-frames): "
        f"mean {j['mean']:.3f} mm, p95 {j['p95']:.3f}, max {j['max']:.3f}; "
        + ", ".join(f"{g} {x:.3f}" for g, x in c["joints_mm_by_group"].items()),
        f"violin: rotation mean {v['rotation_deg']['mean']:.3f} deg (p95 {v['rotation_deg']['p95']:.3f}), "
        f"translation mean {v['translation_mm']['mean']:.3f} mm (p95 {v['translation_mm']['p95']:.3f}); "
        f"{100 * v['frames_fitted']:.2f}% of frames fitted",
        f"bow: translation mean {b['translation_mm']['mean']:.3f} mm (p95 {b['translation_mm']['p95']:.3f}); "
        f"rotation about the stick mean {b['about_stick_deg']['mean']:.3f} deg (p95 "
        f"{b['about_stick_deg']['p95']:.3f}), "
        f"about y {b['about_y_deg']['mean']:.3f} (p95 {b['about_y_deg']['p95']:.3f}), "
        f"about z {b['about_z_deg']['mean']:.3f} (p95 {b['about_z_deg']['p95']:.3f}); "
        f"{100 * b['frames_fitted']:.2f}% of frames fitted",
    ]
    if "note_f1" in c:
        n = c["note_f1"]
        lines.append(
            f"oracle note F1: original {n['original']:.4f}, imported {n['imported']:.4f}, difference "
            f"{n['difference']:+.4f}"
        )
    return "\n".join(lines)
