"""``make eval-transcription``: how well the notes are heard on violins T never trained on, and what the
guided motion then plays. Whole test takes (their MIDI, their motion), rendered in conditions outside
T's training audio, each read by every transcriber and each given to guided generation.

    python -m violin_lightning.commands.eval_transcription experiment=demo [t_ckpt=...] [ckpt=...] [motion=false]
                                                  [takes=N] [conditions=[...]] [sources=[t,tracker]]

**Conditions** (the rows, :func:`conditions`):

* ``NumPy synthesiser``: the take's own audio, the training timbre (the reference row);
* ``randomiser, held-out seeds``: the randomised renderings of :mod:`violin_lightning.data.randomise`
  with draw seeds from :data:`~violin_lightning.data.randomise.HELD_OUT_SEED` up, which T's
  training never draws (one draw per take);
* ``FluidSynth <soundfont>``: every FluidSynth soundfont on the machine (:func:`find_soundfonts`,
  counted once by real path); with none, or without the ``fluidsynth`` command, one line says so and
  these rows and the ones below are skipped;
* on the renderings of one soundfont (``base_soundfont``, FluidR3_GM when present): a room of each
  RT60 in ``rooms`` heard by each microphone of ``room_distances``
  (:func:`~violin_lightning.data.randomise.apply_room`: ``close``, the direct sound 12 dB over the
  reverberation, or ``distant``, 3 dB under it), noise
  at each SNR in ``noise_snr_db`` (:func:`~violin_lightning.data.randomise.add_noise`, ``noise_kind``)
  and the randomiser's accompaniment (``accompaniment_timbre``, the harmony of the take's own score) at each
  violin-to-accompaniment SNR in ``accompaniment_snr_db``
  (:func:`~violin_lightning.data.randomise.mix_at_snr`). Applied to the synthesiser's own audio they
  would be inside T's training distribution, so they are applied to FluidSynth's.

**Transcribers** (``sources``): ``t`` (T from ``t_ckpt``, read as guided generation reads it:
:func:`~violin_lightning.models.guidance.notes_from_audio`), ``tracker`` (pyin,
:func:`~violin_lightning.models.transcriber.track_notes`) and ``basic-pitch`` (Spotify's note
transcriber through onnxruntime, when it is importable: ``pip install --no-deps basic-pitch==0.4.0``
plus ``pip install onnxruntime resampy==0.4.3``; otherwise one line says so and its columns are
empty). Each is scored as read and tidied: the notes the guide would play
(:func:`~violin_lightning.data.guide.guide_from_notes` with ``tidy=True``: the guide's tidy step, then
the score validator). The tracker's and basic-pitch's notes do not depend on T; they are kept in
``cache`` by a hash of the audio, so a second run for another T reads them back.

**Scores**, per whole take, then the mean over takes: note F1 and onset F1 against the take's MIDI
(:func:`~violin_lightning.metrics.notes.note_f1`, :func:`~violin_lightning.metrics.notes.onset_f1`:
mir_eval, onset tolerance 50 ms, no offset). With ``motion``, the guided motion of each condition's
audio (:func:`violin_lightning.generation.generate` with ``guide=t``, as ``violin-generate`` makes it,
long-form over the whole take), read by the oracle against the take's MIDI and its true motion:
note F1, string accuracy, L1 and Jerk over the true motion's Jerk.

**Outputs** (``out``): ``notes.md|csv`` (note F1 per condition and transcriber, with the motion's
measures), ``onsets.md|csv`` (onset F1), ``per_take.csv`` (every take's numbers), each with its
protocol (``*.protocol.json``).
"""

from __future__ import annotations

import glob
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from violin_lightning.errors import InputError

#: The labels of the table's transcribers (their column order: ``validate.TRANSCRIPTION_SOURCES``).
LABELS = {"t": "T", "tracker": "tracker", "basic-pitch": "basic-pitch"}
#: The motion's columns.
MOTION_COLUMNS = ("motion note F1", "string acc", "L1", "L1 ×training", "Jerk ×GT")
#: Version of the cached tracker and basic-pitch notes (bump when either changes).
NOTES_CACHE_VERSION = 1
PROG = "eval-transcription"


def _say(msg: str) -> None:
    print(f"{PROG}: {msg}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------ what is installed


def find_soundfonts(patterns=None) -> list[str]:
    """Every soundfont in the usual system folders (``patterns``: globs, by default
    :data:`violin_lightning.data.audio.SOUNDFONT_GLOBS`), counted once by its real path (Debian's
    ``default-GM`` and ``MuseScore_General`` names are links to files that are found anyway), sorted by
    file name. A link whose target is missing is not a soundfont."""
    from violin_lightning.data.audio import SOUNDFONT_GLOBS

    seen: dict[str, None] = {}
    for pattern in SOUNDFONT_GLOBS if patterns is None else patterns:
        for f in sorted(glob.glob(pattern)):
            real = os.path.realpath(f)
            if os.path.isfile(real):
                seen.setdefault(real, None)
    return sorted(seen, key=lambda p: (Path(p).name.lower(), p))


def fluidsynth_soundfonts() -> tuple[list[str], str | None]:
    """``(soundfonts, notice)``: the soundfonts FluidSynth can render with, or none and the one line that
    says why (no ``fluidsynth`` command, or no soundfont)."""
    if shutil.which("fluidsynth") is None:
        return ([],
                "no fluidsynth command (apt install fluidsynth fluid-soundfont-gm): the FluidSynth "
                "conditions are skipped")
    found = find_soundfonts()
    if not found:
        return ([],
                "no FluidSynth soundfont found (apt install fluid-soundfont-gm): the FluidSynth conditions are skipped")
    return found, None


def basic_pitch_available() -> bool:
    """Whether basic-pitch and onnxruntime (its runtime here) can be imported."""
    return all(importlib.util.find_spec(m) is not None for m in ("basic_pitch", "onnxruntime"))


BASIC_PITCH_NOTICE = ("basic-pitch is not importable (pip install --no-deps basic-pitch==0.4.0 && pip install "
                      "onnxruntime resampy==0.4.3): its columns are skipped")  # fmt: skip

_BASIC_PITCH_MODEL = None


def basic_pitch_notes(audio: np.ndarray, sr: int) -> np.ndarray:
    """basic-pitch's notes ``[N, 4]`` (onset_s, offset_s, pitch, velocity) of mono ``audio`` at ``sr`` Hz,
    with its ONNX model (inside its wheel) through onnxruntime and its default settings."""
    import logging

    import soundfile as sf

    global _BASIC_PITCH_MODEL
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # basic-pitch warns at import about every runtime it does not find
    try:
        from basic_pitch import FilenameSuffix, build_icassp_2022_model_path
        from basic_pitch.inference import Model, predict

        if _BASIC_PITCH_MODEL is None:
            _BASIC_PITCH_MODEL = Model(build_icassp_2022_model_path(FilenameSuffix.onnx))
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "audio.wav"
            y = np.asarray(audio, np.float32)
            sf.write(path, y.mean(axis=1) if y.ndim == 2 else y, int(sr), subtype="FLOAT")
            import contextlib
            import io

            with contextlib.redirect_stdout(io.StringIO()):  # "Predicting MIDI for ..."
                _, _, events = predict(str(path), _BASIC_PITCH_MODEL)
    finally:
        root.setLevel(level)
    notes = [(float(s), float(e), float(p), float(np.clip(round(127 * float(a)), 1, 127))) for s, e, p, a, *_ in events]
    notes.sort()
    return np.asarray(notes, np.float64).reshape(-1, 4)


# ------------------------------------------------------------------------------------- conditions


@dataclass
class Condition:
    """One row: ``kind`` ``numpy`` | ``randomised`` | ``fluidsynth`` | ``room`` | ``noise`` |
    ``accompaniment``; ``soundfont`` (FluidSynth's, also the base of the degraded rows); ``value``
    (RT60 s, SNR dB, or the held-out draw's index)."""

    name: str
    kind: str
    soundfont: str | None = None
    value: float | None = None
    extra: dict = field(default_factory=dict)


def _sf_name(path: str) -> str:
    return Path(path).stem


def conditions(cfg, soundfonts: list[str]) -> list[Condition]:
    """The rows of the table for ``cfg`` (see the module docstring), given the soundfonts found."""
    out = [Condition("NumPy synthesiser (training timbre)", "numpy")]
    for k in range(int(cfg.held_out_draws)):
        out.append(Condition(f"randomiser, held-out seeds{'' if k == 0 else f' ({k + 1})'}", "randomised", value=k))
    for sf in soundfonts:
        out.append(Condition(f"FluidSynth {_sf_name(sf)}", "fluidsynth", sf))
    if soundfonts:
        want = str(cfg.base_soundfont)
        base = next((s for s in soundfonts if _sf_name(s) == want), soundfonts[0])
        b = _sf_name(base)
        for d in cfg.room_distances:
            for rt in cfg.rooms:
                out.append(Condition(f"{b} + room RT60 {float(rt):g} s, {d} mic", "room", base, float(rt),
                                     {"distance": str(d)}))
        for snr in cfg.noise_snr_db:
            out.append(Condition(f"{b} + {cfg.noise_kind} noise {float(snr):g} dB SNR", "noise", base, float(snr),
                                 {"kind": str(cfg.noise_kind)}))  # fmt: skip
        for snr in cfg.accompaniment_snr_db:
            out.append(Condition(f"{b} + accompaniment {float(snr):+g} dB", "accompaniment", base, float(snr),
                                 {"timbre": str(cfg.accompaniment_timbre)}))  # fmt: skip
    if cfg.get("conditions"):
        keep = [str(c) for c in cfg.conditions]
        unknown = [c for c in keep if c not in [o.name for o in out]]
        if unknown:
            raise InputError(f"conditions: {unknown} are not rows of this table (the rows: {[o.name for o in out]})")
        out = [o for o in out if o.name in keep]
    return out


class Renderer:
    """A take's audio in each condition; FluidSynth renders each soundfont once per take."""

    def __init__(self, take, score, index: int) -> None:
        self.take, self.score, self.index = take, score, int(index)
        self.sr, self.n = int(take.sample_rate), len(take.audio)
        self._fs: dict[str, np.ndarray] = {}

    def fluidsynth(self, soundfont: str) -> np.ndarray:
        from violin_lightning.data.audio import render_fluidsynth

        if soundfont not in self._fs:
            self._fs[soundfont] = render_fluidsynth(self.score, sample_rate=self.sr, duration=self.n / self.sr,
                                                    soundfont=soundfont, timeout_s=300)  # fmt: skip
        return self._fs[soundfont]

    def audio(self, c: Condition) -> np.ndarray:
        from violin_lightning.data import randomise as rz

        seed = self.index
        if c.kind == "numpy":
            y = np.asarray(self.take.audio, np.float32)
            return y.mean(axis=1) if y.ndim == 2 else y
        if c.kind == "randomised":
            draws = rz.draw_conditions(rz.HELD_OUT_SEED + 1000 * int(c.value) + seed)
            return np.asarray(rz.render_randomised(self.score, self.sr, draws, n_samples=self.n), np.float32)
        fs = self.fluidsynth(c.soundfont)
        if c.kind == "fluidsynth":
            return fs
        if c.kind == "room":
            return np.asarray(rz.apply_room(fs, self.sr, c.value, seed, distance=c.extra["distance"]), np.float32)
        if c.kind == "noise":
            return np.asarray(rz.add_noise(fs, self.sr, c.value, c.extra["kind"], seed), np.float32)
        if c.kind == "accompaniment":
            other = rz.accompaniment(self.score, self.sr, self.n, seed, timbre=c.extra["timbre"])
            return np.asarray(rz.mix_at_snr(fs, other, c.value), np.float32)
        raise ValueError(f"unknown condition kind {c.kind!r}")


# ---------------------------------------------------------------------------------------- reading


def _cached(cache: Path | None, source: str, audio: np.ndarray, sr: int, fps: float, read) -> np.ndarray:
    """``read()``'s notes, kept in ``cache`` under a hash of the source, the audio and its rate."""
    if cache is None:
        return read()
    h = hashlib.sha256(f"{source}/{NOTES_CACHE_VERSION}/{sr}/{fps:g}/".encode())
    h.update(np.ascontiguousarray(audio, np.float32).tobytes())
    path = Path(cache) / f"{source}-{h.hexdigest()[:24]}.npy"
    if path.is_file():
        return np.load(path)
    notes = np.asarray(read(), np.float64).reshape(-1, 4)
    from violin_lightning.utils import atomic_write

    atomic_write(path, lambda tmp: np.save(tmp, notes), keep_suffix=True)
    return notes


def read_notes(source: str, audio: np.ndarray, sr: int, fps: float, n_frames: int, t=None, t_spec=None,
               cache: Path | None = None) -> np.ndarray:  # fmt: skip
    """The notes ``source`` (``t``, ``tracker`` or ``basic-pitch``) reads from ``audio``, as read."""
    from violin_lightning.models.guidance import notes_from_audio

    if source == "t":
        mel = t_spec.mel(audio, sr, "the rendered audio")
        return notes_from_audio("t", audio, sr, t_spec.fps, len(mel), mel, t_spec.window, t)[0]
    if source == "tracker":
        return _cached(cache, source, audio, sr, fps, lambda: notes_from_audio("tracker", audio, sr, fps, n_frames)[0])
    if source == "basic-pitch":
        return _cached(cache, source, audio, sr, fps, lambda: basic_pitch_notes(audio, sr))
    raise ValueError(f"unknown transcriber {source!r}")


def tidied(notes: np.ndarray, n_frames: int, fps: float) -> np.ndarray:
    """The notes the guide plays for a transcription ``notes``: tidied and validated as a score
    (:func:`~violin_lightning.data.guide.guide_from_notes`; none when nothing is playable)."""
    from violin_lightning.data.guide import guide_from_notes

    g = guide_from_notes(notes, n_frames, fps, tidy=True) if len(notes) else None
    return np.zeros((0, 4)) if g is None else g.notes


def score_notes(ref: np.ndarray, est: np.ndarray) -> dict[str, float]:
    """``{"note_f1", "onset_f1"}`` of ``est`` against ``ref`` (mir_eval, onset 50 ms, no offset)."""
    from violin_lightning.metrics.notes import note_measures

    return note_measures(ref, est)


def motion_measures(x: np.ndarray, gt: np.ndarray, ref: np.ndarray, fps: float) -> dict[str, float]:
    """The oracle's note F1 and string accuracy of the whole generated motion ``x [F, 77, 3]`` against the
    take's MIDI ``ref`` and true motion ``gt``, L1 against ``gt`` and Jerk over ``gt``'s Jerk."""
    import torch

    from violin_lightning import instrument as ins
    from violin_lightning.metrics import functional as fn
    from violin_lightning.metrics.notes import oracle_measures

    n = min(len(x), len(gt))
    x, gt = np.asarray(x[:n], np.float64), np.asarray(gt[:n], np.float64)
    om = oracle_measures(ins.decode(x, fps), ins.decode(gt, fps), ref)
    mask = torch.from_numpy(np.isfinite(gt).all(axis=(1, 2)))[None]
    xt, gtt = torch.from_numpy(x)[None], torch.from_numpy(np.nan_to_num(gt))[None]
    jerk_gt = float(fn.jerk(gtt, mask, fps=fps))
    return {"motion note F1": om["note_f1"], "string acc": om["string_accuracy"], "L1": float(fn.l1(xt, gtt, mask)),
            "Jerk ×GT": float(fn.jerk(xt, mask, fps=fps)) / jerk_gt if jerk_gt > 0 else float("nan")}  # fmt: skip


# ------------------------------------------------------------------------------------------- run


def _columns(sources) -> list[str]:
    return [c for s in sources for c in (LABELS[s], f"{LABELS[s]} tidied")]


def evaluate_transcription(cfg) -> dict:
    """The table for ``cfg`` (``conf/eval_transcription.yaml``): returns ``rows`` (per condition, the
    means over takes), ``per_take``, the paths written and the notices printed."""
    import hydra
    from tqdm.auto import tqdm

    from violin_lightning import checkpoints, geometry, validate
    from violin_lightning.data.features import notes_array
    from violin_lightning.data.score import Score
    from violin_lightning.data.take import Take
    from violin_lightning.metrics.table import write_table

    validate.check_eval_transcription(cfg)
    t0 = time.time()
    notices: list[str] = []

    def notice(msg: str) -> None:
        notices.append(msg)
        _say(msg)

    soundfonts, why = fluidsynth_soundfonts()
    if why:
        notice(why)
    sources = [str(s) for s in cfg.sources]
    if "basic-pitch" in sources and not basic_pitch_available():
        notice(BASIC_PITCH_NOTICE)
        sources = [s for s in sources if s != "basic-pitch"]
    conds = conditions(cfg, soundfonts)
    device = checkpoints.resolve_device(str(cfg.device))
    t = checkpoints.load_t(cfg.t_ckpt, device) if "t" in sources else None
    t_spec = checkpoints.t_data_spec(t) if t is not None else None
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("test")
    fps = float(dm.fps)
    names = dm.split_take_names(str(cfg.split))
    if cfg.get("takes"):
        names = names[: int(cfg.takes)]
    if not names:
        raise InputError(f"split: the {cfg.split} split of {cfg.data.data_dir} holds no takes")
    cache = Path(str(cfg.cache)) if cfg.get("cache") else None
    per_take: list[dict] = []
    bar = tqdm(total=len(names) * len(conds), desc=PROG, unit="take", dynamic_ncols=True, disable=not cfg.progress)
    with tempfile.TemporaryDirectory() as tmp:
        for i, name in enumerate(names):
            take = Take.load(Path(str(cfg.data.data_dir)) / name)
            ref = notes_array(take.midi)
            score = Score.from_pretty_midi(take.midi, name=take.piece)
            render = Renderer(take, score, i)
            gt = geometry.to_model_tensor(take.joints, take.bow, take.violin) if cfg.motion else None
            performer = dm.performers.index(take.performer)
            for c in conds:
                bar.set_postfix_str(f"{name}: {c.name}")
                y = render.audio(c)
                n_frames = int(len(y) / render.sr * fps) + 1
                row = {"condition": c.name, "take": name}
                for s in sources:
                    raw = read_notes(s, y, render.sr, fps, n_frames, t, t_spec, cache)
                    f = t_spec.fps if s == "t" else fps
                    for label, est in ((LABELS[s], raw), (f"{LABELS[s]} tidied", tidied(raw, n_frames, f))):
                        m = score_notes(ref, est)
                        row[label], row[f"{label} onset"] = m["note_f1"], m["onset_f1"]
                if cfg.motion:
                    row.update(_guided_motion(cfg, y, render.sr, Path(tmp) / name, performer, gt, ref, fps))
                per_take.append(row)
                bar.update(1)
    bar.close()
    note_cols = _columns(sources)
    rows, onset_rows = [], []
    train_l1 = None
    for c in conds:
        got = [r for r in per_take if r["condition"] == c.name]
        mean = {k: float(np.nanmean([r[k] for r in got])) for k in got[0] if k not in ("condition", "take")}
        if c.kind == "numpy" and "L1" in mean:
            train_l1 = mean["L1"]
        rows.append({"method": c.name, **{k: mean.get(k) for k in note_cols + list(MOTION_COLUMNS)}})
        onset_rows.append({"method": c.name, **{k: mean.get(f"{k} onset") for k in note_cols}})
    for r in rows:
        r["L1 ×training"] = r["L1"] / train_l1 if train_l1 and r.get("L1") is not None else None
    protocol = {
        "sampler": f"DDIM-{int(cfg.steps)} (eta 0)" if cfg.motion else "n/a (no motion)", "steps": int(cfg.steps),
        "seeds": [0], "n_windows": "whole takes", "ard_model": "n/a", "takes": len(names), "split": str(cfg.split),
        "data": str(cfg.data.data_dir), "transcriber": str(cfg.t_ckpt) if t is not None else "n/a",
        "motion_checkpoint": str(cfg.ckpt) if cfg.motion else "n/a", "soundfonts": soundfonts,
        "scoring": "mir_eval, onset tolerance 50 ms, no offset; mean over whole takes",
        "tidied": "the notes the guide plays: data.guide.tidy_transcription, then the score validator",
        "held_out_seeds": "randomise.HELD_OUT_SEED + 1000 k + take index", "notices": notices,
        "elapsed_s": round(time.time() - t0),
    }  # fmt: skip
    out = Path(str(cfg.out))
    fmt = {c: ".3f" for c in [*note_cols, *MOTION_COLUMNS]} | {"L1": ".4f", "L1 ×training": ".2f", "Jerk ×GT": ".2f"}
    cols = ["method", *note_cols, *(MOTION_COLUMNS if cfg.motion else ())]
    md, _ = write_table(rows, out / "notes", cols, protocol, title="Note F1 by condition (mean over whole takes)",
                        float_format=fmt)  # fmt: skip
    md_on, _ = write_table(onset_rows, out / "onsets", ["method", *note_cols], protocol,
                           title="Onset F1 by condition (mean over whole takes)", float_format=fmt)  # fmt: skip
    take_cols = [*note_cols, *(f"{k} onset" for k in note_cols),
                 *(c for c in MOTION_COLUMNS if cfg.motion and c != "L1 ×training")]
    write_table([{"method": f"{r['condition']} / {r['take']}", **r} for r in per_take], out / "per_take",
                ["method", *take_cols], protocol, float_format=".4f")  # fmt: skip
    _say(f"wrote {md}, {md_on} and {out / 'per_take.csv'} ({len(names)} takes x {len(conds)} conditions, "
         f"{time.time() - t0:.0f} s)")  # fmt: skip
    return {"rows": rows, "onset_rows": onset_rows, "per_take": per_take, "notes_md": md, "onsets_md": md_on,
            "notices": notices, "conditions": [c.name for c in conds], "sources": sources}  # fmt: skip


def generate_defaults() -> dict:
    """``violin-generate``'s defaults (``conf/generate.yaml``) for the options :func:`_guided_motion` does
    not set: the long-form mode, its cross-fade or overlap, the guide's mode and rows, the skeleton."""
    from omegaconf import OmegaConf

    from violin_lightning.config import CONFIG_PATH

    g = OmegaConf.load(Path(CONFIG_PATH) / "generate.yaml")  # plain values: no composition needed
    return {"mode": str(g.mode), "blend": float(g.blend), "overlap": float(g.overlap),
            "inpaint_join": str(g.inpaint_join),
            "guide_mode": str(g.guide_mode), "guide_rows": str(g.guide_rows), "skeleton": str(g.skeleton),
            "smooth": float(g.smooth), "sampler": str(g.sampler), "eta": float(g.eta)}  # fmt: skip


def _guided_motion(cfg, y: np.ndarray, sr: int, stem: Path, performer: int, gt, ref, fps: float) -> dict:
    """The guided motion of ``y`` (``violin-generate``'s whole-take path with T's guide), measured."""
    import contextlib
    import io

    import soundfile as sf

    from violin_lightning.generation import generate

    wav, out = stem.with_suffix(".wav"), stem.with_name(f"{stem.name}-motion")
    sf.write(wav, y, int(sr), subtype="FLOAT")
    try:
        with contextlib.redirect_stderr(io.StringIO()):  # generate's own report, once per take and condition
            generate(wav, cfg.ckpt, out, performer=int(performer), steps=int(cfg.steps), video=False, bvh=False,
                     progress=False, guide="t", t_ckpt=cfg.t_ckpt, device=str(cfg.device), overwrite=True,
                     **generate_defaults())  # fmt: skip
        x = np.load(out / "motion.npz")["x_local"]
    finally:
        shutil.rmtree(out, ignore_errors=True)
        wav.unlink(missing_ok=True)
    return motion_measures(x, gt, ref, fps)


def main(argv: list[str] | None = None) -> None:
    """``python -m violin_lightning.commands.eval_transcription [overrides]`` (Hydra;
    ``conf/eval_transcription.yaml``)."""
    import hydra

    from violin_lightning import validate
    from violin_lightning.commands import cli
    from violin_lightning.config import CONFIG_PATH

    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="eval_transcription")
    def _hydra_main(cfg) -> None:
        try:
            r = evaluate_transcription(cfg)
        except InputError as err:
            cli.say_error(PROG, err)
            raise SystemExit(2) from None
        print(Path(r["notes_md"]).read_text())
        print(Path(r["onsets_md"]).read_text())

    cli.hydra_command(PROG, "eval_transcription", validate.check_eval_transcription, _hydra_main, argv)


if __name__ == "__main__":
    main()
