"""Generation from Python: :func:`generate` (audio file and M checkpoint in, the output folder out) and
its steps: loading the inputs, sampling the long-form motion (the guide, the snap, the skeleton),
writing ``motion.npz``/``transcription.mid``/``motion.bvh``, the preview and the replay.
``violin-generate`` (:mod:`violin_lightning.commands.generate`) is its command line; the outputs are described
there.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from violin_lightning import animation, checkpoints, export, geometry, render, validate
from violin_lightning.data.guide import stream as guide_stream
from violin_lightning.errors import InputError
from violin_lightning.metrics.seams import seam_jerk, smooth_seams
from violin_lightning.models.guidance import guide_for_audio, snap_to_guide
from violin_lightning.models.motion.longform import SamplerSettings, generate_long, notes_from_motion_long
from violin_lightning.models.rigid import fit_skeleton
from violin_lightning.models.smoothing import smooth_motion
from violin_lightning.utils import atomic_output_dir, check_output_dir

#: Peak amplitude below which the input counts as silent.
SILENCE_PEAK = 1e-4
GenerateError = InputError  # the error every bad input to generation raises


def _say(msg: str) -> None:
    print(f"violin-generate: {msg}", file=sys.stderr, flush=True)


def _replay(tmp: Path, a, how: str, x: np.ndarray, spec, seed: int) -> tuple[dict, int | None, str]:
    """``replay.wav``/``replay.mid`` from A's reading of ``x``: ``(files, n_notes, message)``."""
    if a is None:
        return {}, None, f"replay.wav skipped: {how}"
    notes = notes_from_motion_long(a, x, spec.window)
    return export.write_replay(tmp, notes, len(x) / spec.fps, spec.fps,
                               seed=seed), len(notes), f"replay: {how}; {len(notes)} notes"


def generate(
    audio_path, ckpt, out_dir, performer: int = 0, sampler: str = "ddim", steps: int = 50, eta: float = 0.0,
    mode: str = "autoregressive", overlap: float = 0.25, seed: int = 0, device: str = "auto", a_ckpt=None,
    video: bool = True, progress: bool = True, *, window: int | None = None, batch_windows: int = 16,
    blend: float = 0.0,
    camera: str = "side", bvh: bool = True, postfilter: bool = False, overwrite: bool = False, guide: str = "none",
    t_ckpt=None, guide_mode: str = "constrain", guide_rows: str = "hands", guide_midi=None, skeleton: str = "planted",
    smooth: float = 0.0, inpaint_join: str = "fuse", formats=None, rig: str | None = None, root: str = "keep",
    export_fps: float | None = None,
) -> dict:
    """Generate motion for ``audio_path`` with the M checkpoint ``ckpt`` into the folder ``out_dir``
    (options as in ``conf/generate.yaml``). Returns ``out_dir``, ``files``, ``n_frames``, ``duration_s``,
    ``fps``, ``window``, ``mode``, ``windows``, ``rounds``, ``seams`` (and ``seams_postfilter``),
    ``bvh_error_mm``, ``bvh_bone_variation_mm``, ``replay_notes``, ``timings`` (s per stage), ``rtf``
    (sampling s / audio s), ``rtf_total`` and ``messages``. ``guide``: "t" (T from ``t_ckpt`` transcribes the
    audio), "tracker", "midi" (the notes of ``guide_midi``, a MIDI file aligned to the audio) or "none"; the
    motion follows it (``guide_mode`` "constrain" or "snap", ``guide_rows``
    "contact" or "hands"; :mod:`violin_lightning.models.guidance`) and ``transcription.mid`` is written.
    ``formats``: the files beside ``motion.npz`` (:data:`violin_lightning.animation.FORMATS`; default
    ``motion.bvh`` when ``bvh``); ``rig``, ``root`` and ``export_fps``: the BVH's preset, the root's motion and the
    frame rate of the BVH and marker files (:mod:`violin_lightning.animation`, ``docs/animation.md``).
    Bad input raises :class:`InputError`."""
    t_start, timings, messages = time.perf_counter(), {}, []

    def note(msg: str) -> None:
        messages.append(msg)
        _say(msg)

    validate.check_generate_options(sampler, steps, eta, mode, overlap, performer, window, batch_windows, camera, seed,
                                    guide, guide_mode, guide_rows, skeleton, blend, smooth, inpaint_join)  # fmt: skip
    formats = ("npz", "bvh") if formats is None and bvh else ("npz",) if formats is None else formats
    formats = validate.check_animation_options(formats, rig, root, export_fps)
    audio_path, ckpt, out_dir = Path(audio_path), Path(ckpt), Path(out_dir)
    check_output_dir(out_dir, overwrite)
    t0 = time.perf_counter()
    audio, sr, m, spec, (a, how), t = _load_inputs(audio_path, ckpt, device, window, guide_mode, a_ckpt, guide, t_ckpt,
                                                   performer)
    timings["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mel = spec.mel(audio, sr, f"audio file {audio_path}")
    timings["features"] = time.perf_counter() - t0
    duration, F, W = audio.shape[0] / sr, mel.shape[0], spec.window
    if float(np.abs(audio).max()) < SILENCE_PEAK:
        note(f"{audio_path} is silent (peak < {SILENCE_PEAK:g}); generating motion for silence")
    _say(f"{audio_path.name}: {duration:.2f} s at {sr} Hz -> {F} frames at {spec.fps:g} fps; M windows of {W} frames "
         f"(from {spec.source}); {mode}, {sampler}-{steps}, device {m.device}")  # fmt: skip
    validate.check_steps(sampler, steps, m, f"M checkpoint {ckpt}")
    t0 = time.perf_counter()
    plan, notes, msg = guide_for_audio(guide, audio, sr, mel, spec.fps, W, t, int(seed), guide_midi, progress=progress)
    note(f"{msg}; M was trained with guide: {m.training_guide_source()}")
    timings["transcribe"] = time.perf_counter() - t0
    with atomic_output_dir(out_dir, overwrite) as tmp:
        t0 = time.perf_counter()
        lf = _sample_motion(m, mel, int(performer), W,
                            SamplerSettings(sampler, int(steps), float(eta), int(seed), progress),
                            mode, overlap, int(batch_windows), plan, guide_mode, guide_rows, skeleton, float(blend),
                            float(smooth), str(inpaint_join))  # fmt: skip
        timings["sample"] = time.perf_counter() - t0
        x = lf.x
        if not np.isfinite(x).all():
            raise InputError(f"M checkpoint {ckpt} produced non-finite motion")
        seams = seam_jerk(x, lf.junctions, lf.blends)
        smoothed = smooth_seams(x, lf.junctions) if postfilter and lf.junctions else None
        t0 = time.perf_counter()
        meta = dict(performer=int(performer), sampler=sampler, steps=int(steps), eta=float(eta), mode=mode, window=W,
                    guide=guide, guide_mode=guide_mode, guide_rows=guide_rows, guided=plan is not None,
                    skeleton=skeleton,
                    smooth=float(smooth), inpaint_join=str(inpaint_join), overlap_frames=lf.overlap, seed=int(seed),
                    window_starts=np.asarray(lf.starts, np.int64),
                    junctions=np.asarray(lf.junctions, np.int64), checkpoint=str(ckpt), audio=str(audio_path),
                    audio_sample_rate=int(sr))  # fmt: skip
        if smoothed is not None:
            meta["x_local_smoothed"] = smoothed
        files, world, bvh_err = _write_motion(tmp, x, spec.fps, meta, notes, guide != "none", audio_path, note,
                                              _Animation(formats, rig, root, export_fps, audio, sr, int(performer)))
        timings["export"] = time.perf_counter() - t0
        n_notes = _preview_and_replay(tmp, files, timings, x, world, audio, sr, spec, video, camera, progress, a, how,
                                      int(seed), note)  # fmt: skip
    timings["total"] = time.perf_counter() - t_start
    result = {
        "out_dir": out_dir, "files": {k: out_dir / v.name for k, v in files.items()}, "n_frames": F,
        "duration_s": duration, "fps": spec.fps, "window": W, "mode": mode, "windows": len(lf.starts),
        "rounds": lf.rounds, "seams": seams, "bvh_error_mm": bvh_err,
        "seams_postfilter": seam_jerk(smoothed, lf.junctions, lf.blends) if smoothed is not None else None,
        "bvh_bone_variation_mm": export.bone_length_variation(world[0]), "replay_notes": n_notes,
        "timings": timings, "rtf": timings["sample"] / duration, "rtf_total": timings["total"] / duration,
        "messages": messages,
    }  # fmt: skip
    _say(f"wrote {out_dir} ({', '.join(sorted(result['files']))}); sampling {timings['sample']:.1f} s (RTF "
         f"{result['rtf']:.2f}), total {timings['total']:.1f} s; seam jerk ratio {seams['ratio']:.2f}"
         + (f"; BVH round trip {bvh_err['mean_mm']:.2f} mm mean" if bvh_err else ""))  # fmt: skip
    return result


def _load_inputs(audio_path: Path, ckpt: Path, device: str, window, guide_mode: str, a_ckpt, guide: str, t_ckpt,
                 performer):
    """``(audio, sr, M, data spec, (A, how A was found), T)``: the audio file, the M checkpoint with
    its data settings, the A that replays the motion and, for ``guide="t"``, the transcriber; a window,
    guide mode or performer that M does not have is an :class:`InputError`."""
    from violin_lightning.data.features import check_recording, read_audio

    audio, sr = read_audio(audio_path)
    audio = check_recording(audio, sr, f"audio file {audio_path}")
    m = checkpoints.load_m(ckpt, checkpoints.resolve_device(device))
    spec = checkpoints.data_spec(m, window)
    validate.check_window(spec.window, spec.n_prev, f"M checkpoint {ckpt}")
    validate.check_guide_mode(guide_mode, m, f"M checkpoint {ckpt}")
    a, how = checkpoints.find_a(m, a_ckpt)
    t = checkpoints.load_t(t_ckpt, m.device) if guide == "t" else None
    if not 0 <= int(performer) < spec.n_performers:
        raise InputError(f"performer {performer} is outside 0..{spec.n_performers - 1} for M checkpoint {ckpt}")
    return audio, sr, m, spec, (a, how), t


def _sample_motion(
    m, mel: np.ndarray, performer: int, W: int, settings: SamplerSettings, mode: str, overlap: float,
    batch_windows: int,
    plan, guide_mode: str, guide_rows: str, skeleton: str, blend: float = 0.0, smooth: float = 0.0,
    inpaint_join: str = "impose",
):
    """M's long-form motion for the whole mel (:func:`~violin_lightning.models.motion.longform.generate_long`),
    constrained to or snapped onto the guide ``plan`` when there is one, then fitted to one skeleton
    (``skeleton``; the rows the guide set stay), after the optional post-filter (``smooth``, a Gaussian of that
    many frames, :func:`~violin_lightning.models.smoothing.smooth_motion`)."""
    targets = plan.targets(guide_rows) if plan is not None and guide_mode == "constrain" else None
    stream = guide_stream(plan, len(mel)) if plan is not None and m.hparams.get("guide_conditioning") else None
    lf = generate_long(m, mel, performer, W, settings, mode=mode, overlap=overlap, batch_windows=batch_windows,
                       targets=targets, stream=stream, blend=blend, join=inpaint_join)  # fmt: skip
    if plan is not None and guide_mode == "snap":
        lf.x = snap_to_guide(lf.x, plan).astype(np.float32)
    post = smooth > 0 or skeleton != "raw"
    pinned = None if plan is None or not post else torch.from_numpy((targets or plan.targets("hands"))[0])[None]
    if smooth > 0:  # the guide's rows stay
        lf.x = smooth_motion(torch.from_numpy(lf.x)[None], smooth, pinned)[0].numpy()
    if skeleton != "raw":  # one length per bone over the whole piece; the rows the guide set stay
        lf.x = fit_skeleton(torch.from_numpy(lf.x)[None], skeleton, pinned)[0].numpy()
    if m.device.type == "cuda":
        torch.cuda.synchronize()
    return lf


@dataclass
class _Animation:
    """What ``formats=`` asks for beyond ``motion.npz``, and what the marker recording needs."""

    formats: tuple[str, ...]
    rig: str | None
    root: str
    fps: float | None
    audio: np.ndarray
    sample_rate: int
    performer: int


def _write_motion(tmp: Path, x: np.ndarray, fps: float, meta: dict, notes, transcription: bool, audio_path: Path, note,
                  anim: _Animation):  # fmt: skip
    """``(files, world, bvh_error)``: ``motion.npz``, ``transcription.mid`` (the guide's ``notes``,
    when ``transcription``) and the files of ``anim.formats``: ``motion.bvh`` (with its round-trip error; None
    without a BVH, or without bvhio to read it back), ``motion.c3d`` / ``motion.trc`` with their recording's
    audio, MIDI and sidecar, in ``tmp``; ``world`` is the motion anchored in the world."""
    files = {"motion.npz": export.write_motion_npz(tmp / "motion.npz", x, fps, **meta)}
    if transcription:
        files["transcription.mid"] = export.write_notes_midi(tmp / "transcription.mid", notes, audio_path.stem)
    world = geometry.anchor_to_world(x)
    bvh_err = None
    if "bvh" in anim.formats:
        bvh_err = _write_bvh(tmp, world[0], fps, anim, files, note)
    markers = tuple(f for f in ("c3d", "trc") if f in anim.formats)
    if markers:
        joints, bow, violin = world
        out_fps = fps if anim.fps is None else float(anim.fps)
        if out_fps != fps:
            joints, bow, violin = animation.resample_motion(joints, bow, violin, fps, out_fps)
        joints, bow, violin = animation.place_root(joints, anim.root, bow, violin)
        more = animation.write_markers(tmp, joints, bow, violin, out_fps, anim.audio, anim.sample_rate, notes, markers,
                                       performer=str(anim.performer), piece=audio_path.stem)  # fmt: skip
        files.update({p.name: p for p in more.values()})
    return files, world, bvh_err


def _write_bvh(tmp: Path, joints: np.ndarray, fps: float, anim: _Animation, files: dict, note):
    """``motion.bvh``: :func:`violin_lightning.export.write_bvh`'s file (our names, the rest posture) unless a
    ``rig``, ``root=in_place`` or another frame rate is asked for, then
    :func:`violin_lightning.animation.write_rig_bvh`'s; returns the round-trip error of the former (None for the
    latter)."""
    path = tmp / "motion.bvh"
    if anim.rig is None and anim.root == "keep" and anim.fps in (None, fps):
        files["motion.bvh"] = export.write_bvh(path, joints, fps)
        try:
            return export.bvh_roundtrip_error(files["motion.bvh"], joints)
        except ImportError:
            note("bvhio is not installed: the BVH round trip is not checked")
            return None
    files["motion.bvh"] = animation.write_rig_bvh(path, joints, fps, anim.rig, anim.root, anim.fps)
    return None


def _preview_and_replay(
    tmp: Path, files: dict, timings: dict, x: np.ndarray, world, audio: np.ndarray, sr: int, spec, video: bool,
    camera: str, progress: bool, a, how: str, seed: int, note,
) -> int | None:
    """The preview (when ``video``) and the replay of A's reading of ``x`` in ``tmp``, added to
    ``files`` and timed in ``timings``; returns the replay's number of notes (None without A)."""
    t0 = time.perf_counter()
    if video:
        more, msg = render.write_preview(tmp, x, world, audio, sr, spec.fps, camera, progress)
        files.update(more)
        if msg:
            note(msg)
    timings["preview"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    more, n_notes, msg = _replay(tmp, a, how, x, spec, seed)
    files.update(more)
    (_say if more else note)(msg)
    timings["replay"] = time.perf_counter() - t0
    return n_notes
