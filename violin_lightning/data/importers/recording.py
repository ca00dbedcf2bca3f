"""One recording (markers or a BVH, + audio + MIDI) -> one take that ``Take.load`` accepts and
``data=takes`` trains on.

:func:`import_recording` reads the marker file (:mod:`.markers`; for a BVH, :mod:`.bvh` and the
instruments' markers), checks it against the marker map (:mod:`.marker_map`), puts the MIDI and the
mocap on the audio's clock (:mod:`.align`: a sync event, or correlation with the audio's onsets;
offset and drift), fills short gaps, optionally low-passes, samples the markers at the take's
frames (:mod:`.processing`), computes the 73 joints and the violin's and bow's poses (rigid fits to
their templates, calibrated from a static trial when there is one), and writes the take with a
report (``import_report.txt`` in the take, everything under ``extra.import`` in ``meta.json``, the
per-frame fit residuals in ``import_residuals.npz``), atomically: on any error nothing is written.

The take's clock is the audio's: it spans the part of the audio that the mocap covers, its MIDI
is the MIDI file mapped onto it.

Companion files are found by the recording's stem unless given: ``<stem>.wav`` (or ``.flac``),
``<stem>.mid`` (or ``.midi``), ``<stem>.json`` (``performer``, ``piece``, optionally
``audio_timecode``), ``<stem>_static.c3d`` / ``.trc`` (a static trial) and, for a BVH,
``<stem>_instruments.c3d`` / ``.trc`` (the violin's and bow's markers).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pretty_midi

from violin_lightning import skeleton as sk
from violin_lightning.data.importers import processing as pr
from violin_lightning.data.importers.marker_map import MarkerMap, solve_joints
from violin_lightning.data.importers.markers import MARKER_SUFFIXES, MarkerData, read_markers
from violin_lightning.data.take import KNOWN_FPS, MIDI_TAIL_S, Take
from violin_lightning.errors import RecordingError, RecordingWarning, TakeError

REPORT_FILE = "import_report.txt"
#: Per-frame rigid-fit residuals of a take: ``<object>_rms_mm [F]`` and ``<object>_markers [F]``.
RESIDUALS_FILE = "import_residuals.npz"
AUDIO_SUFFIXES = (".wav", ".flac")
MIDI_SUFFIXES = (".mid", ".midi")


@dataclass
class ImportOptions:
    """Options of an import (the command line's, see ``violin-import --help``)."""

    marker_map: str | os.PathLike | None = None  # name in conf/import or a YAML path; None: the default
    static: os.PathLike | None = None  # static trial; None: <stem>_static.* when it exists
    use_static: bool = True
    audio: os.PathLike | None = None
    midi: os.PathLike | None = None
    performer: str | None = None
    piece: str | None = None
    name: str | None = None  # the take's folder name (default: the marker file's stem)
    units: str | None = None  # overrides the file's declared unit and the map's
    up: str | None = None
    forward: str | None = None  # the file axis the performer faces (over the map's); None: detected
    fps: int = 60
    max_gap_frames: int = 12
    max_fill_error_mm: float = pr.MAX_FILL_ERROR_MM  # gap fills estimated worse than this are masked
    lowpass_hz: float = 0.0
    max_residual_mm: float | None = None  # None: the map's residual_threshold_mm
    overwrite: bool = False
    progress: bool = False
    # Clocks (see align.py): align MIDI and mocap to the audio unless given.
    align: bool = True
    max_offset_s: float = 10.0
    offset_midi: float | None = None  # audio time of the MIDI's zero (s)
    drift_midi_ppm: float | None = None
    offset_mocap: float | None = None  # audio time of the mocap's first frame (s)
    drift_mocap_ppm: float | None = None
    # BVH recordings.
    bvh_map: str | os.PathLike | None = None
    instruments: os.PathLike | None = None


@dataclass
class Motion:
    """The solved motion of a marker recording on the take's frame grid."""

    joints: np.ndarray  # [F, 73, 3]
    violin: np.ndarray  # [F, 4, 3]
    bow: np.ndarray  # [F, 4, 3]
    fps: int
    report: dict = field(default_factory=dict)
    residuals: dict = field(default_factory=dict)  # per take frame: <obj>_rms_mm, <obj>_markers


# --- companions -------------------------------------------------------------------------------------


def _companion(markers: Path, given, suffixes: tuple[str, ...], what: str, option: str, required: bool = True):
    if given is not None:
        p = Path(given)
        if not p.is_file():
            raise RecordingError(p, f"{what} file (--{option}) does not exist")
        return p
    for s in suffixes:
        p = markers.with_suffix(s)
        if p.is_file():
            return p
    if required:
        raise RecordingError(
            markers.with_suffix(suffixes[0]),
            f"no {what} next to the marker file (looked for {', '.join(markers.stem + s for s in suffixes)}); "
            f"give it with --{option}",
        )
    return None


def _static_path(markers: Path, opts: ImportOptions) -> Path | None:
    if opts.static is not None:
        p = Path(opts.static)
        if not p.is_file():
            raise RecordingError(p, "static trial (--static) does not exist")
        return p
    if not opts.use_static:
        return None
    for s in MARKER_SUFFIXES:
        p = markers.with_name(f"{markers.stem}_static{s}")
        if p.is_file():
            return p
    return None


def _sidecar(markers: Path) -> dict:
    p = markers.with_suffix(".json")
    if not p.is_file():
        return {}
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise RecordingError(p, f"sidecar is not readable JSON ({e})") from e
    if not isinstance(d, dict):
        raise RecordingError(p, "sidecar must be a JSON object (performer, piece)")
    return d


# --- templates --------------------------------------------------------------------------------------


def rigid_templates(mmap: MarkerMap, static: MarkerData | None) -> tuple[dict[str, np.ndarray], dict]:
    """``({object: template [K, 3]}, report)``: from the static trial when given (its landmarks'
    fit calibrates each template), else the map's."""
    out, rep = {}, {}
    for obj, spec in mmap.rigid.items():
        labels = list(spec.markers)
        need = [*labels, *spec.landmarks]
        lacking = [lab for lab in need if static is not None and lab not in static.labels]
        if static is not None and spec.landmarks and lacking and not spec.template:
            raise RecordingError(
                static.path, f"static trial lacks {obj} label(s) {', '.join(lacking)} (map {mmap.path.name}); "
                f"the {obj} template has no positions to fall back on"
            )
        if static is not None and spec.landmarks and not lacking:
            cols = [static.index(lab) for lab in [*labels, *spec.landmarks]]
            P = static.points[:, cols]
            tpl, res = pr.calibrate_template(P, len(labels), np.stack(list(spec.landmarks.values())))
            if np.isnan(tpl).any():
                bad = labels[int(np.flatnonzero(np.isnan(tpl).any(1))[0])]
                raise RecordingError(static.path,
                                     f"static trial: {obj} marker {bad!r} could not be calibrated "
                                     f"(missing in every frame)")
            if res * 1e3 > mmap.residual_threshold_mm:
                raise RecordingError(
                    static.path,
                    f"static trial: the {obj} landmarks ({', '.join(spec.landmarks)}) do not match their positions "
                    f"in the map (RMS residual {res * 1e3:.1f} mm > {mmap.residual_threshold_mm} mm)",
                )
            out[obj] = tpl
            given = np.stack([spec.template[lab] for lab in labels]) if spec.template else None
            rep[obj] = {"template": f"calibrated from {static.path.name}", "landmark_rms_mm": round(res * 1e3, 3)}
            if given is not None:
                rep[obj]["differs_from_map_mm"] = round(float(np.linalg.norm(tpl - given, axis=1).max() * 1e3), 2)
        elif spec.template:
            out[obj] = np.stack(list(spec.template.values()))
            why = f" (the static trial lacks {', '.join(lacking[:3])})" if static is not None and lacking else ""
            rep[obj] = {"template": f"from the map {mmap.path.name}{why}"}
        else:
            raise RecordingError(
                mmap.path,
                f"rigid.{obj}: its template has no positions; a static trial is needed to calibrate it (--static)"
            )
    return out, rep


# --- the motion -------------------------------------------------------------------------------------


def solve_motion(
    md: MarkerData,
    mmap: MarkerMap,
    templates: dict[str, np.ndarray],
    fps: int,
    source_frames: np.ndarray | None = None,
    max_gap_frames: int = 12,
    lowpass_hz: float = 0.0,
    max_residual_mm: float | None = None,
    body: bool = True,
    max_fill_error_mm: float | None = pr.MAX_FILL_ERROR_MM,
) -> Motion:
    """Joints and poses on the take's grid. ``source_frames [F]``: the (fractional) marker frame of
    each take frame (default: the same clock, resampled from the file's rate to ``fps``).
    ``body=False``: only the violin and bow (the joints come from elsewhere, e.g. a BVH).
    ``max_fill_error_mm``: gap fills estimated worse than this are left out and their take frames
    masked (:func:`_mask_unfilled`); None: every gap of up to ``max_gap_frames`` is filled."""
    path = md.path
    used, P = _used_markers(md, mmap, body)
    ratio = md.fps / fps
    max_gap_src = max(int(np.floor(max_gap_frames * ratio + 1e-9)), 0)
    # The rigid fits leave missing markers out; only markers that joints use are filled.
    joint_labels = set()
    for j in sk.JOINTS if body else ():
        joint_labels.update(mmap.joint_labels(j))
    fill_cols = np.array([lab in joint_labels for lab in used])
    max_err = None if max_fill_error_mm is None else max_fill_error_mm * 1e-3
    P, filled, gap_runs = pr.fill_gaps(P, max_gap_src, columns=fill_cols, max_error=max_err,
                                       reach=int(round(pr.FILL_PROBE_S * md.fps)))  # fmt: skip
    if lowpass_hz and lowpass_hz > 0:
        try:
            P = pr.lowpass(P, md.fps, lowpass_hz)
        except ValueError as e:
            raise RecordingError(path, f"--lowpass-hz: {e}") from e
    if source_frames is None:
        n = int(np.floor((md.n_frames - 1) / ratio + 1e-9)) + 1
        source_frames = np.arange(n) * ratio
    F = len(source_frames)
    Q = pr.sample_at(P, source_frames)
    masked = _mask_unfilled(Q, gap_runs, len(P), source_frames, max_gap_frames)
    pts = {lab: Q[:, k] for k, lab in enumerate(used)}
    joints = _solve_joints_on_grid(mmap, pts, F, path) if body else np.full((F, sk.J, 3), np.nan)
    threshold = (max_residual_mm if max_residual_mm is not None else mmap.residual_threshold_mm) * 1e-3
    poses, rigid_rep, residuals = {}, {}, {}
    for obj, spec in mmap.rigid.items():
        poses[obj], rigid_rep[obj], obj_residuals = _fit_rigid_object(obj, list(spec.markers), pts, templates[obj],
                threshold, path)
        residuals.update(obj_residuals)
    joint_gaps = {j: int(np.isnan(joints[:, sk.JOINT_INDEX[j]]).any(-1).sum()) for j in sk.JOINTS} if body else {}
    report = {
        "markers_used": len(used),
        "marker_gaps": _marker_gap_report(mmap, used, gap_runs, joint_labels),
        "marker_gap_frames_filled": int(filled.sum()),
        "fills_masked": _fills_masked_report(gap_runs, used, masked, max_fill_error_mm),
        "rigid": rigid_rep,
        "joint_gap_frames": {j: n for j, n in joint_gaps.items() if n},
    }
    return Motion(joints=joints, violin=poses["violin"], bow=poses["bow"], fps=int(fps), report=report,
                  residuals=residuals)


def _mask_unfilled(Q: np.ndarray, gap_runs: list, n_src: int, source_frames: np.ndarray,
                   max_gap_frames: int) -> np.ndarray:  # fmt: skip
    """Mask, in the markers sampled on the take's grid ``Q [F, M, 3]``, the take frames of every gap left
    unfilled for its fill error (``gap_runs`` over ``n_src`` file frames, :func:`~.processing.fill_gaps`): an
    interior run of them
    shorter than ``max_gap_frames + 1`` is widened to that length about its centre (NaN), since the cache
    interpolates shorter runs and would pass the gap off as measured. Returns the take frames masked ``[F]``."""
    F = Q.shape[0]
    out = np.zeros(F, bool)
    for k, rs in enumerate(gap_runs):
        left = [(s, e) for s, e, filled, err in rs if err is not None and not filled]
        if not left:
            continue
        flag = np.zeros(n_src, np.float64)
        for s, e in left:
            flag[s:e] = 1.0
        near = pr.sample_at(flag[:, None], source_frames)[:, 0] > 0  # take frames that touch the gap
        for s, e in pr.runs(near):
            if 0 < s and e < F and e - s <= max_gap_frames:
                s = int(np.clip(s - (max_gap_frames + 1 - (e - s)) // 2, 0, F - max_gap_frames - 1))
                e = s + max_gap_frames + 1
            Q[s:e, k] = np.nan
            out[s:e] = True
    return out


def _fills_masked_report(gap_runs: list, used: list[str], masked: np.ndarray, bound_mm: float | None) -> dict:
    """The report's fills left out for their estimated error: runs, file frames, the take frames masked,
    the bound and the markers with the most."""
    left = [(used[k], e - s, err) for k, rs in enumerate(gap_runs) for s, e, f, err in rs if err is not None and not f]
    per: dict[str, int] = {}
    for lab, _, _ in left:
        per[lab] = per.get(lab, 0) + 1
    finite = [err for *_, err in left if np.isfinite(err)]
    return {
        "max_fill_error_mm": bound_mm, "runs": len(left), "file_frames": int(sum(n for _, n, _ in left)),
        "take_frames": int(masked.sum()), "untestable_runs": len(left) - len(finite),
        "worst_estimate_mm": _r(max(finite) * 1e3, 1) if finite else None,
        "markers": dict(sorted(per.items(), key=lambda kv: -kv[1])[:8]),
    }  # fmt: skip


def face_forward(motion: Motion, md: MarkerData) -> None:
    """Turn a marker recording whose forward axis was not given so that the performer faces our +y.
    The heading is the mean direction of the pelvis frame's forward axis (``geometry.pelvis_frame``: the
    spine's up crossed with the left-to-right hip axis) over the frames that have it; the turn is the
    multiple of 90 degrees about z that brings it nearest +y, so that a file axis becomes +y exactly and a
    file that faces +y already is left as it is. Sets ``md.forward`` (the file axis now +y) and
    ``md.forward_from``."""
    from violin_lightning import geometry
    from violin_lightning.data.importers.markers import axes_rotation

    with np.errstate(invalid="ignore", divide="ignore"):
        y = geometry.pelvis_frame(np.asarray(motion.joints, np.float64))[:, :3, 1][:, :2]
        y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    ok = np.isfinite(y).all(-1)
    if not ok.any():
        md.forward_from = "not detected (no frame has the pelvis and the hips)"
        return
    v = y[ok].mean(0)
    turn = 90.0 - float(np.degrees(np.arctan2(v[1], v[0])))  # degrees about z that bring it onto +y
    k = int(np.round(turn / 90.0)) % 4
    off = abs((turn - 90.0 * k + 180.0) % 360.0 - 180.0)
    c, s_ = [1, 0, -1, 0][k], [0, 1, 0, -1][k]
    Rz = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]], np.float64)
    if k:
        motion.joints = motion.joints @ Rz.T
        for pose in (motion.violin, motion.bow):
            pose[:, :3] = np.einsum("ij,fjk->fik", Rz, pose[:, :3])
            pose[:, 3] = pose[:, 3] @ Rz.T
    f = axes_rotation(md.up, None, md.path).T @ (Rz.T @ np.array([0.0, 1.0, 0.0]))  # the file axis now +y
    i = int(np.argmax(np.abs(f)))
    md.forward = ("+" if f[i] > 0 else "-") + "xyz"[i]
    md.forward_from = (f"detected from the pelvis, {off:.0f} degrees off it" + ("" if k else "; not turned")
                       + ("" if off <= 30 else "; the performer faces between two axes: give --forward"))  # fmt: skip


def _used_markers(md: MarkerData, mmap: MarkerMap, body: bool) -> tuple[list[str], np.ndarray]:
    """``(labels, points [N, M, 3])`` of the markers the map uses (only the rigid objects' unless
    ``body``); a marker a joint needs that is missing in every frame is an error."""
    path = md.path
    mmap.check_labels(md.labels, path, rigid_only=not body)
    used = mmap.labels(rigid_only=not body)
    cols = [md.index(lab) for lab in used]
    P = md.points[:, cols]
    raw_missing = np.isnan(P).any(-1)
    # Markers a joint needs that are never present.
    never = {lab for lab, k in zip(used, range(len(used))) if raw_missing[:, k].all()}
    if never and body:
        for j in sk.JOINTS:
            dead = [lab for lab in mmap.joint_labels(j) if lab in never]
            if dead:
                raise RecordingError(
                    path,
                    f"joint {j}: marker(s) {', '.join(dead)} are missing (NaN) in every frame (map {mmap.path.name})"
                )
    return used, P


def _solve_joints_on_grid(mmap: MarkerMap, pts: dict[str, np.ndarray], F: int, path: Path) -> np.ndarray:
    """The 73 joints ``[F, J, 3]`` from the sampled markers; a joint that no frame can compute is an error."""
    joints = solve_joints(mmap, pts, F)
    for j in sk.JOINTS:
        if np.isnan(joints[:, sk.JOINT_INDEX[j]]).all():
            labs = mmap.joint_labels(j)
            raise RecordingError(
                path, f"joint {j}: its markers ({', '.join(labs)}) are never all present in the take's span; "
                f"it cannot be computed (map {mmap.path.name})"
            )
    return joints


def _units_hint(X: np.ndarray, template: np.ndarray, threshold: float) -> str | None:
    """Where the markers fit their template once scaled by a unit's factor (a file in metres read as
    millimetres, ...): the advice to give, else None."""
    for factor, what in ((1000.0,
                          "read as 1000 times too small: the file is in metres, not millimetres? try --units m"),
                         (0.001, "read as 1000 times too large: the file is in millimetres? try --units mm"),
                         (10.0, "read as 10 times too small: the file is in centimetres? try --units cm"),
                         (0.1, "read as 10 times too large: try --units mm")):  # fmt: skip
        _, rms, n = pr.rigid_fit(X * factor, template)
        ok = n >= pr.MIN_RIGID_MARKERS
        if ok.any() and float(np.median(rms[ok])) <= threshold:
            return f"they fit it when {what} (--units wins over the unit the file declares)"
    return None


#: A rigid object whose markers left after some are missing throughout fix its rotation about their
#: weakest axis worse than this, per millimetre of marker noise, cannot be fitted (degrees).
MAX_DEGREES_PER_MM = 5.0


def _check_markers_seen(obj: str, labels: list[str], X: np.ndarray, template: np.ndarray, path: Path) -> None:
    """Markers of a rigid object missing in every frame: the object is fitted on the others, with a
    warning that bounds the rotation error they leave (``1 mm / sqrt(lambda_min)``, the weakest axis of
    their template's inertia about its centroid); an error when that is over :data:`MAX_DEGREES_PER_MM`
    (the bow's three stick markers without the frog's lie almost on a line: its roll is not fixed)."""
    seen = ~np.isnan(X).any(-1).all(0)
    if seen.all() or seen.sum() < pr.MIN_RIGID_MARKERS:
        return  # all there, or too few: the fit's own error names it
    q = template[seen] - template[seen].mean(0)
    cov = q.T @ q
    inertia = np.trace(cov) * np.eye(3) - cov
    lam = float(np.linalg.eigvalsh(inertia)[0])
    deg = float(np.degrees(1e-3 / np.sqrt(max(lam, 1e-12))))
    missing = ", ".join(lab for lab, k in zip(labels, seen) if not k)
    kept = ", ".join(lab for lab, k in zip(labels, seen) if k)
    if deg > MAX_DEGREES_PER_MM:
        raise RecordingError(path, f"{obj}: marker(s) {missing} are missing in every frame, and the others ({kept}) "
                             f"lie almost on a line: they fix its rotation about that line to "
                             f"{deg:.0f} degrees per mm of "
                             "marker noise, so its pose cannot be fitted; check the "
                             "labels, or add the marker")  # fmt: skip
    warnings.warn(RecordingWarning(f"{path}: {obj}: marker(s) {missing} are missing in every frame; its pose is fitted "
                                   f"on {kept}, which fix its rotation to about {deg:.1f} degrees "
                                   f"per mm of marker noise"), stacklevel=2)  # fmt: skip


def _fit_rigid_object(
    obj: str, labels: list[str], pts: dict[str, np.ndarray], template: np.ndarray, threshold: float, path: Path
) -> tuple[np.ndarray, dict, dict[str, np.ndarray]]:
    """``(pose [F, 4, 3], report, residuals)`` of one rigid object fitted to its markers' template
    per frame (NaN where its residual is over ``threshold``, m). Too few markers in every frame, or
    markers that do not move rigidly in more than :data:`~.processing.NONRIGID_FRACTION` of the
    fitted frames, is an error."""
    X = np.stack([pts[lab] for lab in labels], 1)
    _check_markers_seen(obj, labels, X, template, path)
    pose, rms, n_used = pr.rigid_fit(X, template)
    fitted = n_used >= pr.MIN_RIGID_MARKERS
    if not fitted.any():
        most = int(n_used.max()) if len(n_used) else 0
        raise RecordingError(
            path,
            f"{obj}: fewer than {pr.MIN_RIGID_MARKERS} of its markers ({', '.join(labels)}) are present in every "
            f"frame (at most {most}); its pose cannot be fitted",
        )
    over = fitted & (rms > threshold)
    if over.sum() > pr.NONRIGID_FRACTION * fitted.sum():
        worst = _worst_marker(X, pose, template, labels)
        hint = _units_hint(X, template, threshold)
        raise RecordingError(
            path,
            f"{obj}: markers {', '.join(labels)} do not move rigidly with the template: RMS residual median "
            f"{np.nanmedian(rms[fitted]) * 1e3:.1f} mm, over the {threshold * 1e3:.1f} mm threshold in "
            f"{100.0 * over.sum() / fitted.sum():.0f}% of the frames (largest misfit: {worst}); "
            + (hint or "check the labels and the template, or raise --max-residual-mm"),
        )
    pose[over] = np.nan
    residuals = {f"{obj}_rms_mm": (rms * 1e3).astype(np.float32), f"{obj}_markers": n_used.astype(np.int8)}
    r = rms[fitted] * 1e3
    report = {
        "markers": labels,
        "rms_mm": {"median": _r(np.median(r)), "p95": _r(np.percentile(r, 95)), "max": _r(r.max())},
        "threshold_mm": _r(threshold * 1e3),
        "frames_over_threshold": int(over.sum()),
        "frames_with_too_few_markers": int((~fitted).sum()),
        "frames_with_a_missing_marker": int((fitted & (n_used < len(labels))).sum()),
    }
    return pose, report, residuals


def _marker_gap_report(mmap: MarkerMap, used: list[str], gap_runs: list, joint_labels: set[str]) -> dict:
    """Per marker with gaps (in the file's frames): runs, frames, filled runs and the longest run;
    a marker only a rigid object uses names it (its gaps are left out of the fit, never filled)."""
    per_marker = {}
    rigid_of = {lab: obj for obj, spec in mmap.rigid.items() for lab in spec.markers}
    for k, lab in enumerate(used):
        rs = gap_runs[k]
        if rs:
            per_marker[lab] = {
                "runs": len(rs), "frames": int(sum(e - s for s, e, *_ in rs)),
                "filled_runs": int(sum(f for _, _, f, _ in rs)), "longest": int(max(e - s for s, e, *_ in rs)),
            }  # fmt: skip
            if lab in rigid_of and lab not in joint_labels:
                per_marker[lab]["rigid"] = rigid_of[lab]
    return per_marker


def _r(x: float, nd: int = 3) -> float:
    return round(float(x), nd)


def _worst_marker(X: np.ndarray, pose: np.ndarray, template: np.ndarray, labels: list[str]) -> str:
    from violin_lightning import geometry

    fit = geometry.points_to_world(np.broadcast_to(template, X.shape), pose)
    with np.errstate(invalid="ignore"):
        err = np.nanmedian(np.linalg.norm(fit - X, axis=-1), axis=0)
    k = int(np.nanargmax(err))
    return f"{labels[k]} off by {err[k] * 1e3:.0f} mm"


def take_gaps(joints: np.ndarray, violin: np.ndarray, bow: np.ndarray, max_gap_frames: int) -> dict:
    """The take's gaps as the data pipeline sees them: runs of frames with any NaN; interior runs of
    up to ``max_gap_frames`` are interpolated by the cache, the rest masked."""
    bad = np.isnan(joints).any((1, 2)) | np.isnan(violin).any((1, 2)) | np.isnan(bow).any((1, 2))
    rs = pr.runs(bad)
    F = len(bad)
    fill = [(s, e) for s, e in rs if e - s <= max_gap_frames and s > 0 and e < F]
    mask = [(s, e) for s, e in rs if (s, e) not in set(fill)]
    return {
        "runs": len(rs), "frames": int(bad.sum()), "fraction": _r(bad.mean() if F else 0.0, 4),
        "interpolated_runs": len(fill), "interpolated_frames": int(sum(e - s for s, e in fill)),
        "masked_runs": len(mask), "masked_frames": int(sum(e - s for s, e in mask)),
        "longest": int(max((e - s for s, e in rs), default=0)), "max_gap_frames": int(max_gap_frames),
        "masked": [[int(s), int(e)] for s, e in mask[:50]],
    }  # fmt: skip


# --- audio and MIDI ---------------------------------------------------------------------------------


def read_audio(path: Path) -> tuple[np.ndarray, int]:
    """Mono float32 audio of a recording (any format the project reads,
    :func:`~violin_lightning.data.features.read_audio`)."""
    from violin_lightning.data.features import read_audio as read_any

    y, sr = read_any(path)
    y = y.mean(axis=1) if y.ndim == 2 else y
    return np.ascontiguousarray(y, np.float32), int(sr)


def read_midi(path: Path) -> pretty_midi.PrettyMIDI:
    try:
        return pretty_midi.PrettyMIDI(str(path))
    except Exception as e:  # mido raises OSError, EOFError, KeyError, ValueError ... on bad files
        raise RecordingError(path, f"unreadable MIDI ({type(e).__name__}: {e})") from e


def map_midi(
    midi: pretty_midi.PrettyMIDI, offset_s: float, rate: float, t_end: float
) -> tuple[pretty_midi.PrettyMIDI, dict]:
    """The MIDI on the take's clock: ``t_take = offset_s + rate * t_midi``; notes that start outside
    ``[0, t_end)`` are dropped and ends are cut at ``t_end + MIDI_TAIL_S``."""
    out = pretty_midi.PrettyMIDI(initial_tempo=120.0)
    kept = dropped = 0
    for inst in midi.instruments:
        new = pretty_midi.Instrument(program=inst.program, is_drum=inst.is_drum, name=inst.name)
        for n in inst.notes:
            s, e = offset_s + rate * n.start, offset_s + rate * n.end
            if s < 0 or s >= t_end:
                dropped += 1
                continue
            new.notes.append(pretty_midi.Note(velocity=n.velocity, pitch=n.pitch, start=s,
                                              end=min(e, t_end + MIDI_TAIL_S)))
            kept += 1
        if new.notes:
            out.instruments.append(new)
    return out, {"notes": kept, "notes_dropped_outside_the_take": dropped}


# --- writing ----------------------------------------------------------------------------------------


def save_take_with_report(
    take: Take, final: Path, report_text: str, overwrite: bool, residuals: dict | None = None
) -> Path:
    """``Take.save`` plus ``import_report.txt`` (and ``import_residuals.npz``), atomically (a staging
    folder renamed into place)."""
    final = Path(final)
    if final.exists() and not overwrite:
        raise RecordingError(final, "take already exists (pass --overwrite to replace it)")
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".import", dir=final.parent))
    old = None
    try:
        inner = staging / f".{final.name}"
        try:
            take.save(inner)
        except TakeError as e:
            raise RecordingError(final, f"the imported take is not valid: {e.problem}") from e
        (inner / REPORT_FILE).write_text(report_text)
        if residuals:
            np.savez(inner / RESIDUALS_FILE, **residuals)
        if final.exists():
            old = staging / ".old"
            final.rename(old)
        inner.rename(final)
    except BaseException:
        if old is not None and old.exists() and not final.exists():
            old.rename(final)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    take.path = final
    return final


# --- the import -------------------------------------------------------------------------------------


@dataclass
class ImportResult:
    take: Take
    take_dir: Path
    report: dict
    text: str


def _audio_timecode(audio_path: Path, side: dict) -> float | None:
    from violin_lightning.data.importers.align import bwf_time_reference, parse_timecode

    tc = side.get("audio_timecode")
    if tc:
        return parse_timecode(str(tc), float(side.get("audio_timecode_rate", 30.0)), audio_path.with_suffix(".json"))
    return bwf_time_reference(audio_path)


def _rigid_poses_on_source_clock(md: MarkerData, mmap: MarkerMap, templates: dict) -> tuple[np.ndarray, np.ndarray]:
    """The violin's and bow's poses at every frame of the marker file (raw markers, no filling):
    what the bow changes are read from before the clocks are known."""
    out = []
    for obj in ("violin", "bow"):
        spec = mmap.rigid[obj]
        X = md.points[:, [md.index(lab) for lab in spec.markers]]
        pose, _, _ = pr.rigid_fit(X, templates[obj])
        out.append(pose)
    return out[0], out[1]


def fit_clocks(
    opts: ImportOptions,
    audio: np.ndarray,
    sr: int,
    audio_path: Path,
    midi: pretty_midi.PrettyMIDI,
    midi_path: Path,
    mocap_path: Path,
    mocap_duration: float,
    violin_src: np.ndarray,
    bow_src: np.ndarray,
    src_fps: float,
    md: MarkerData | None,
    mmap: MarkerMap,
    side: dict,
) -> tuple[object, object, dict]:
    """``(midi_fit, mocap_fit, report)``: the MIDI's and the mocap's clocks on the audio's."""
    from violin_lightning.data.importers import align

    dur_audio = len(audio) / sr
    R = float(opts.max_offset_s)
    onsets = align.midi_onsets(midi)
    _check_clock_spans(opts, onsets, dur_audio, mocap_duration, audio_path, midi_path, mocap_path)
    env = rate = None
    if opts.align and (opts.offset_midi is None or opts.offset_mocap is None or opts.drift_mocap_ppm is None):
        env, rate = align.onset_envelope(audio, sr)
    midi_fit = _fit_midi_clock(opts, env, rate, onsets)
    sync = _mocap_sync_event(audio, sr, audio_path, md, mmap, side, env, R)
    events = align.bow_change_times(violin_src, bow_src, src_fps)
    mocap_fit = _fit_mocap_clock(opts, env, rate, events, mocap_duration, sync)
    mocap_fit.details["bow_changes"] = int(len(events))
    midi_fit.details["onsets"] = int(len(onsets))
    return midi_fit, mocap_fit, {"midi": midi_fit.summary(), "mocap": mocap_fit.summary(), "search_range_s": R}


def _check_clock_spans(
    opts: ImportOptions, onsets: np.ndarray, dur_audio: float, mocap_duration: float, audio_path: Path, midi_path: Path,
    mocap_path: Path,
) -> None:
    """Errors before any clock is fitted: a MIDI without notes, or (when aligning) one whose notes all
    lie outside the audio's span, or a mocap whose length differs from the audio's by more than the
    search range."""
    R = float(opts.max_offset_s)
    if len(onsets) == 0:
        raise RecordingError(midi_path, "MIDI has no notes")
    if opts.align and opts.offset_midi is None:
        inside = (onsets >= -R) & (onsets <= dur_audio + R)
        if not inside.any():
            raise RecordingError(
                midi_path,
                f"MIDI has no notes in the audio's span ({audio_path.name}: 0 to {dur_audio:.1f} s, search range "
                f"±{R:g} s); its notes lie at {onsets[0]:.1f} to {onsets[-1]:.1f} s. Check the file, "
                f"or give --offset-midi",
            )
    if opts.align and opts.offset_mocap is None and abs(dur_audio - mocap_duration) > R:
        raise RecordingError(
            mocap_path,
            f"lasts {mocap_duration:.1f} s but the audio {audio_path.name} lasts {dur_audio:.1f} s: they differ by "
            f"{abs(dur_audio - mocap_duration):.1f} s, beyond the alignment search range (±{R:g} s, --max-offset-s). "
            "Trim them to the same performance, raise --max-offset-s, or give --offset-mocap",
        )


def _override_clock(clock: str, off: float, ppm: float | None):
    """The clock the user gave (``--offset-<clock>``, ``--drift-<clock>-ppm``)."""
    from violin_lightning.data.importers import align

    return align.ClockFit(clock, float(off), float(ppm or 0.0) * 1e-6, method="override",
                          drift_method="override" if ppm is not None else "none")  # fmt: skip


def _fit_midi_clock(opts: ImportOptions, env: np.ndarray | None, rate: float | None, onsets: np.ndarray):
    """The MIDI's clock: the user's, none (``--no-align``), or its onsets correlated with the audio's."""
    from violin_lightning.data.importers import align

    if opts.offset_midi is not None:
        return _override_clock("midi", opts.offset_midi, opts.drift_midi_ppm)
    if not opts.align:
        return align.ClockFit("midi", 0.0, method="none")
    span = (float(onsets[0]) - 1.0, float(onsets[-1]) + 1.0)
    midi_fit = align.fit_clock("midi", env, rate, onsets, span, float(opts.max_offset_s))
    if opts.drift_midi_ppm is not None:
        midi_fit.drift, midi_fit.drift_method = opts.drift_midi_ppm * 1e-6, "override"
    return midi_fit


def _mocap_sync_event(
    audio: np.ndarray, sr: int, audio_path: Path, md: MarkerData | None, mmap: MarkerMap, side: dict,
    env: np.ndarray | None, R: float,
) -> tuple[str, float, dict] | None:
    """``(method, offset_s, details)`` of a sync event between the mocap and the audio: their start
    timecodes, else a clap seen by the clapperboard's markers and heard in the audio; None without one."""
    from violin_lightning.data.importers import align

    tc_m = md.start_timecode_s if md is not None else None
    tc_a = _audio_timecode(audio_path, side) if tc_m is not None else None
    if tc_m is not None and tc_a is not None:
        return ("timecode", tc_m - tc_a, {"mocap_timecode": md.timecode, "audio_timecode_s": round(tc_a, 4)})
    if md is not None and mmap.clap is not None and all(lab in md.labels for lab in mmap.clap) and env is not None:
        c = align.clap_time(md.get(mmap.clap[0]), md.get(mmap.clap[1]), md.fps)
        if c is not None:
            t_a, strength = align.audio_clap_time(audio, sr, c[0] - R, c[0] + R)
            if np.isfinite(t_a):
                return ("clap", t_a - c[0], {"clap_mocap_s": round(c[0], 4), "clap_audio_s": round(t_a, 4),
                                             "clap_distance_mm": round(c[1] * 1e3, 1),
                                             "clap_strength": round(strength, 1)})  # fmt: skip
    return None


def _fit_mocap_clock(
    opts: ImportOptions, env: np.ndarray | None, rate: float | None, events: np.ndarray, mocap_duration: float,
    sync: tuple[str, float, dict] | None,
):
    """The mocap's clock: the user's, none (``--no-align``), or its bow changes correlated with the
    audio's onsets, with the offset of the sync event when there is one."""
    from violin_lightning.data.importers import align

    if opts.offset_mocap is not None:
        return _override_clock("mocap", opts.offset_mocap, opts.drift_mocap_ppm)
    if not opts.align:
        return align.ClockFit("mocap", 0.0, method="none")
    fixed = sync[1] if sync is not None else None
    if len(events) >= 2:
        mocap_fit = align.fit_clock("mocap", env, rate, events, (0.0, mocap_duration), float(opts.max_offset_s),
                                    fixed_offset=fixed)
    else:
        mocap_fit = align.ClockFit("mocap", fixed or 0.0, method="none", confidence=0.0 if fixed is None else 1.0,
                                   low_confidence=fixed is None, details={"reason": "no bow changes"})  # fmt: skip
    if sync is not None:
        mocap_fit.method = sync[0]
        mocap_fit.offset_s = sync[1]
        mocap_fit.details.update(sync[2])
        mocap_fit.confidence, mocap_fit.low_confidence = max(mocap_fit.confidence, 0.9), False
    if opts.drift_mocap_ppm is not None:
        mocap_fit.drift, mocap_fit.drift_method = opts.drift_mocap_ppm * 1e-6, "override"
    return mocap_fit


def import_recording(markers_path: os.PathLike | str, out_dir: os.PathLike | str,
                     opts: ImportOptions | None = None) -> ImportResult:
    """Import one recording (a ``.c3d``/``.trc`` marker file, or a ``.bvh`` with its instruments'
    markers) into ``out_dir / <name>`` (see the module doc)."""
    opts = opts or ImportOptions()
    markers_path = Path(markers_path)
    if opts.fps not in KNOWN_FPS:
        raise RecordingError(markers_path, f"--fps {opts.fps} is not a take frame rate (known: {KNOWN_FPS})")
    if not opts.max_offset_s > 0:
        raise RecordingError(markers_path, f"--max-offset-s must be > 0, got {opts.max_offset_s}")
    is_bvh = markers_path.suffix.lower() == ".bvh"
    mmap = MarkerMap.load(opts.marker_map)
    final = Path(out_dir) / (opts.name or markers_path.stem)
    if final.exists() and not opts.overwrite:
        raise RecordingError(final, "take already exists (pass --overwrite to replace it)")
    units, up = opts.units or mmap.units, opts.up or mmap.up
    audio_path = _companion(markers_path, opts.audio, AUDIO_SUFFIXES, "audio", "audio")
    midi_path = _companion(markers_path, opts.midi, MIDI_SUFFIXES, "MIDI", "midi")
    side = _sidecar(markers_path)
    md, bvh_data, bmap = _read_mocap(markers_path, opts, units, up, mmap.forward)
    performer, piece = _performer_and_piece(markers_path, opts, side, md)
    static_path = _static_path(markers_path, opts)
    static = read_markers(static_path, units, up, force_units=opts.units is not None,
                          forward=md.forward) if static_path else None  # fmt: skip
    templates, tpl_rep = rigid_templates(mmap, static)
    mmap.check_labels(md.labels, md.path, rigid_only=is_bvh)
    audio, sr = read_audio(audio_path)
    midi = read_midi(midi_path)

    # Clocks: the audio's is the take's; MIDI and mocap are mapped onto it.
    violin_src, bow_src = _rigid_poses_on_source_clock(md, mmap, templates)
    mocap_duration = bvh_data.duration if is_bvh else md.duration
    midi_fit, mocap_fit, align_rep = fit_clocks(
        opts, audio, sr, audio_path, midi, midi_path, markers_path, mocap_duration, violin_src, bow_src, md.fps,
        md, mmap, side,
    )  # fmt: skip
    last_mocap = (bvh_data.n_frames - 1) / bvh_data.fps if is_bvh else (md.n_frames - 1) / md.fps
    s0, n_take = _take_span(mocap_fit, len(audio) / sr, sr, last_mocap, opts.fps, markers_path, audio_path)
    t0 = s0 / sr
    t_mocap = mocap_fit.from_audio(t0 + np.arange(n_take) / opts.fps)  # the mocap time of each take frame
    motion = solve_motion(
        md, mmap, templates, opts.fps, t_mocap * md.fps, opts.max_gap_frames, opts.lowpass_hz, opts.max_residual_mm,
        body=not is_bvh, max_fill_error_mm=opts.max_fill_error_mm,
    )  # fmt: skip
    if is_bvh:
        _put_bvh_joints(motion, bmap, bvh_data, t_mocap, markers_path, md)
    elif md.forward is None:
        face_forward(motion, md)
    t_end = n_take / opts.fps
    audio_take = audio[s0 : s0 + int(round(t_end * sr))]
    midi_take, midi_rep = _take_midi(midi, midi_fit, t0, t_end, midi_path)
    gaps = take_gaps(motion.joints, motion.violin, motion.bow, opts.max_gap_frames)
    align_rep["take_start_in_audio_s"] = round(t0, 6)
    align_rep["take_seconds"] = round(t_end, 4)
    report = {
        **_sources_report(markers_path, mmap, md, static_path, tpl_rep, audio_path, len(audio), len(audio_take), sr),
        "midi": {"file": str(midi_path), **midi_rep},
        "alignment": align_rep,
        "alignment_text": [midi_fit.describe(), mocap_fit.describe(),
                           f"take: audio {t0:.3f} to {t0 + t_end:.3f} s"],  # fmt: skip
        "fps": opts.fps,
        "lowpass_hz": float(opts.lowpass_hz or 0.0),
        **motion.report,
        "take_gaps": gaps,
    }
    take = Take(
        joints=motion.joints.astype(np.float32), violin=motion.violin.astype(np.float32),
        bow=motion.bow.astype(np.float32), audio=audio_take, sample_rate=sr, midi=midi_take,
        performer=str(performer), piece=str(piece), fps=opts.fps, source=f"import:{markers_path.name}",
        name=final.name, extra={"import": {k: v for k, v in report.items() if k != "alignment_text"}},
    )  # fmt: skip
    text = format_report(report, final)
    for fit in (midi_fit, mocap_fit):
        if fit.low_confidence:
            warnings.warn(
                f"{final}: low-confidence {fit.clock} alignment ({fit.describe()}); check it, or give "
                f"--offset-{fit.clock}",
                RecordingWarning, stacklevel=2,
            )  # fmt: skip
    if gaps["fraction"] > 0.5:
        warnings.warn(f"{final}: {100 * gaps['fraction']:.0f}% of the take's frames are gaps", RecordingWarning,
                      stacklevel=2)
    save_take_with_report(take, final, text, opts.overwrite, motion.residuals)
    return ImportResult(take=take, take_dir=final, report=report, text=text)


def _take_midi(midi: pretty_midi.PrettyMIDI, midi_fit, t0: float, t_end: float,
               midi_path: Path) -> tuple[pretty_midi.PrettyMIDI, dict]:
    """The MIDI on the take's clock, ``t_take = midi_offset + (1 + drift) t_midi - t0`` (see
    :func:`map_midi`); no note in the take's span is an error."""
    midi_take, midi_rep = map_midi(midi, midi_fit.offset_s - t0, 1.0 + midi_fit.drift, t_end)
    if midi_rep["notes"] == 0:
        raise RecordingError(
            midi_path,
            f"MIDI has no notes in the take's span (audio {t0:.2f} to {t0 + t_end:.2f} s) once aligned "
            f"(offset {midi_fit.offset_s:+.3f} s); check the file or give --offset-midi",
        )
    return midi_take, midi_rep


def _sources_report(
    markers_path: Path, mmap: MarkerMap, md: MarkerData, static_path: Path | None, tpl_rep: dict, audio_path: Path,
    n_audio: int, n_take_audio: int, sr: int,
) -> dict:
    """The report's sources: the recording, the map, the marker file, the static trial, the rigid
    templates and the audio (``n_audio`` samples, of which ``n_take_audio`` are the take's)."""
    return {
        "source": str(markers_path),
        "map": str(mmap.path),
        "marker_file": {"file": str(md.path), "frames": md.n_frames, "fps": md.fps,
                        "units": f"{md.units} ({md.units_from})",
                        "up": f"{md.up} ({md.up_from})", "forward": f"{md.forward} ({md.forward_from})",
                        "labels": len(md.labels)},  # fmt: skip
        "static": str(static_path) if static_path else None,
        "templates": tpl_rep,
        "audio": {"file": str(audio_path), "seconds": _r(n_audio / sr), "sample_rate": sr,
                  "trimmed_s": _r(n_audio / sr - n_take_audio / sr)},  # fmt: skip
    }


def _read_mocap(markers_path: Path, opts: ImportOptions, units: str, up: str, mmap_forward: str | None = None):
    """``(markers, bvh, bvh_map)``: the marker file, or for a BVH the instruments' markers, the BVH
    and its map (None for a marker recording); ``--forward`` (else the marker map's ``forward``) turns the
    markers' heading."""
    forward = opts.forward or mmap_forward
    if markers_path.suffix.lower() != ".bvh":
        return read_markers(markers_path, units, up, force_units=opts.units is not None, forward=forward), None, None
    from violin_lightning.data.importers import bvh as bvh_mod

    bmap = bvh_mod.BvhMap.load(opts.bvh_map)
    bvh_data = bvh_mod.read_bvh(markers_path, bmap)
    inst = _instruments_path(markers_path, opts)
    return read_markers(inst, units, up, force_units=opts.units is not None, forward=forward), bvh_data, bmap


def _performer_and_piece(markers_path: Path, opts: ImportOptions, side: dict, md: MarkerData) -> tuple[str, str]:
    """The take's performer (the option, the sidecar or the marker file's subject: one is required)
    and piece (the option, the sidecar, else the recording's stem)."""
    performer = opts.performer or side.get("performer") or md.subject
    if not performer or not str(performer).strip():
        raise RecordingError(
            markers_path, f"no performer: pass --performer or write it in {markers_path.with_suffix('.json').name}"
        )
    return performer, opts.piece or side.get("piece") or markers_path.stem


def _take_span(
    mocap_fit, dur_audio: float, sr: int, last_mocap: float, fps: int, markers_path: Path, audio_path: Path
) -> tuple[int, int]:
    """``(s0, n_take)``: the audio sample the take starts at and its frames, the part of the audio
    that the aligned mocap covers; less than two frames is an error."""
    t0 = max(0.0, float(mocap_fit.to_audio(0.0)))
    t1 = min(dur_audio, float(mocap_fit.to_audio(last_mocap)))
    s0 = int(np.ceil(t0 * sr - 1e-6))
    t0 = s0 / sr
    n_take = int(np.floor((t1 - t0) * fps + 1e-9)) + 1
    n_take = min(n_take, int(np.floor((dur_audio - t0) * fps + 1e-9)))
    if n_take < 2:
        raise RecordingError(
            markers_path,
            f"the mocap and the audio {audio_path.name} do not overlap once aligned (mocap offset "
            f"{mocap_fit.offset_s:+.3f} s); check the files or give --offset-mocap",
        )
    return s0, n_take


def _put_bvh_joints(motion: Motion, bmap, bvh_data, t_mocap: np.ndarray, markers_path: Path, md: MarkerData) -> None:
    """A BVH recording's joints, sampled at the take's frames, into ``motion`` (with the report's ``bvh``)."""
    from violin_lightning.data.importers import bvh as bvh_mod

    J = bvh_mod.map_joints(bmap, bvh_data)
    motion.joints = pr.sample_at(J, t_mocap * bvh_data.fps)
    motion.report["bvh"] = {"file": str(markers_path), "map": str(bmap.path), "frames": bvh_data.n_frames,
                            "fps": bvh_data.fps, "instruments": str(md.path)}  # fmt: skip


def _instruments_path(bvh_path: Path, opts: ImportOptions) -> Path:
    if opts.instruments is not None:
        p = Path(opts.instruments)
        if not p.is_file():
            raise RecordingError(p, "instrument markers file (--instruments) does not exist")
        return p
    for s in MARKER_SUFFIXES:
        p = bvh_path.with_name(f"{bvh_path.stem}_instruments{s}")
        if p.is_file():
            return p
    raise RecordingError(
        bvh_path.with_name(f"{bvh_path.stem}_instruments.c3d"),
        "a BVH holds no violin or bow: their markers are needed (looked for this file and .trc); give "
        "them with --instruments",
    )


def _marker_gap_lines(mg: dict, frames_filled: int) -> list[str]:
    """The report's lines on the file's marker gaps: the body markers' runs, those filled, and each marker's."""
    if not mg:
        return ["  marker gaps: none"]
    body = {k: v for k, v in mg.items() if "rigid" not in v}
    runs = sum(v["runs"] for v in body.values())
    filled = sum(v["filled_runs"] for v in body.values())
    n_rigid = len(mg) - len(body)
    lines = [
        f"  marker gaps (file frames): {len(body)} body markers, {runs} runs, "
        f"{sum(v['frames'] for v in body.values())} "
        f"frames; {filled} runs filled ({frames_filled} frames), {runs - filled} left as gaps"
        + (f"; {n_rigid} instrument markers (left out of their fits, never filled)" if n_rigid else "")
    ]
    for lab, v in sorted(mg.items(), key=lambda kv: -kv[1]["frames"]):
        what = f"{v['rigid']} marker" if "rigid" in v else f"{v['filled_runs']} filled"
        lines.append(f"    {lab}: {v['runs']} runs, {v['frames']} frames, longest {v['longest']}, {what}")
    return lines


def format_report(rep: dict, take_dir: Path) -> str:
    """The human-readable import report."""
    mf = rep["marker_file"]
    lines = [
        f"import of {rep['source']} -> {take_dir}",
        f"  map: {rep['map']}",
    ]
    if "bvh" in rep:
        b = rep["bvh"]
        lines.append(f"  bvh: {b['frames']} frames at {b['fps']:g} fps, map {b['map']}; instruments "
                     f"from {b['instruments']}")
    lines += [
        f"  markers: {mf['labels']} labels ({rep['markers_used']} used), {mf['frames']} frames at {mf['fps']:g} fps, "
        f"units {mf['units']}, up {mf['up']}, forward {mf.get('forward', 'not set')}",
        f"  take: {rep['fps']} fps; low-pass {'off' if not rep['lowpass_hz'] else str(rep['lowpass_hz']) + ' Hz'}",
        f"  audio: {rep['audio']['file']} ({rep['audio']['seconds']} s at {rep['audio']['sample_rate']} Hz"
        + (f", {rep['audio']['trimmed_s']} s trimmed)" if rep["audio"]["trimmed_s"] > 0 else ")"),
        f"  midi: {rep['midi']['file']} ({rep['midi']['notes']} notes"
        + (f", {rep['midi']['notes_dropped_outside_the_take']} "
           f"outside the take dropped)" if rep["midi"]["notes_dropped_outside_the_take"] else ")"),
    ]
    if "alignment" in rep:
        for line in rep.get("alignment_text", []):
            lines.append("  " + line)
    for obj, t in rep["templates"].items():
        extra = f", landmark RMS {t['landmark_rms_mm']} mm" if "landmark_rms_mm" in t else ""
        extra += (f", differs from the map's by up to "
                  f"{t['differs_from_map_mm']} mm" if "differs_from_map_mm" in t else "")
        lines.append(f"  {obj} template: {t['template']}{extra}")
    for obj, r in rep["rigid"].items():
        q = r["rms_mm"]
        lines.append(
            f"  {obj} fit ({len(r['markers'])} markers): RMS residual median {q['median']} mm, p95 {q['p95']} mm, "
            f"max {q['max']} mm (threshold {r['threshold_mm']} mm); gaps: {r['frames_over_threshold']} frames over the "
            f"threshold, {r['frames_with_too_few_markers']} with fewer than 3 markers; "
            f"{r['frames_with_a_missing_marker']} frames fitted with a marker missing"
        )
    lines += _marker_gap_lines(rep["marker_gaps"], rep.get("marker_gap_frames_filled", 0))
    fm = rep.get("fills_masked") or {}
    if fm.get("runs"):
        lines.append(
            f"  fills left out, estimated worse than {fm['max_fill_error_mm']:g} mm: {fm['runs']} runs "
            f"({fm['file_frames']} file frames; {fm['untestable_runs']} with no measured run near to test on; worst "
            f"estimate {fm['worst_estimate_mm']} mm), masked in {fm['take_frames']} take frames: "
            + ", ".join(f"{lab} {n}" for lab, n in fm["markers"].items()))

    jg = rep["joint_gap_frames"]
    if jg:
        shown = ", ".join(f"{j} {n}" for j, n in sorted(jg.items(), key=lambda kv: -kv[1])[:12])
        lines.append(f"  joint gap frames: {shown}" + (f" and {len(jg) - 12} more joints" if len(jg) > 12 else ""))
    g = rep["take_gaps"]
    lines.append(
        f"  take gaps (max_gap_frames {g['max_gap_frames']}): {g['runs']} runs, {g['frames']} frames "
        f"({100 * g['fraction']:.1f}%), longest {g['longest']}; the cache interpolates {g['interpolated_runs']} runs "
        f"({g['interpolated_frames']} frames) and masks {g['masked_runs']} runs ({g['masked_frames']} frames)"
    )
    if g["masked"]:
        shown = ", ".join(f"{s}-{e - 1}" for s, e in g["masked"][:10])
        lines.append(f"    masked frames: {shown}" + (" ..." if g["masked_runs"] > 10 else ""))
    return "\n".join(lines) + "\n"
