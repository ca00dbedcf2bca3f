"""Validate first: each command's options and inputs, checked before any heavy work (data synthesis,
model load, audio decode, sampling) by one function per command. Each raises
:class:`~violin_lightning.errors.InputError` with one message that names the option or file and what
is wrong; the console scripts turn it into one line on stderr and exit code 2
(:mod:`violin_lightning.commands.cli`).

    check_train(cfg)      violin-train-a, violin-train-m
    check_evaluate(cfg)   violin-evaluate
    check_generate(cfg)   violin-generate
    check_transcribe(cfg) violin-transcribe
    check_eval_transcription(cfg)  make eval-transcription
    check_prepare(args)   violin-prepare
    check_import(args)    violin-import
    check_synth(args)     violin-synth
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from violin_lightning.errors import InputError

CAMERAS = ("side", "front", "top", "left", "back")


def _number(name: str, v: Any, *, integer: bool = False, low: float | None = None, high: float | None = None,
            low_open: bool = False, high_open: bool = False, allow_none: bool = False) -> None:  # fmt: skip
    """``v`` must be a number (an integer when ``integer``) in the given bounds; ``name`` names it."""
    if v is None and allow_none:
        return
    ok_type = isinstance(v, int) and not isinstance(v, bool) if integer else isinstance(v,
            (int, float)) and not isinstance(v, bool)
    if not ok_type or (not integer and not math.isfinite(float(v))):
        raise InputError(f"{name} must be {'an integer' if integer else 'a finite number'}, got {v!r}")
    if low is not None and (v <= low if low_open else v < low):
        raise InputError(f"{name} must be {'>' if low_open else '>='} {low:g}, got {v!r}")
    if high is not None and (v >= high if high_open else v > high):
        raise InputError(f"{name} must be {'<' if high_open else '<='} {high:g}, got {v!r}")


def _bool(name: str, v: Any) -> None:
    """``v`` must be a boolean (``true`` or ``false`` on the command line), not a string or a number."""
    if not isinstance(v, bool):
        raise InputError(f"{name} must be true or false, got {v!r}")


def _choice(name: str, v: Any, choices: tuple) -> None:
    if v not in choices:
        raise InputError(f"{name} must be one of {', '.join(map(str, choices))}; got {v!r}")


def _file(name: str, path: Any, what: str) -> Path:
    p = Path(str(path))
    if not p.exists():
        raise InputError(f"{name}: {what} {p} does not exist")
    if not p.is_file():
        raise InputError(f"{name}: {what} {p} is not a file")
    return p


#: A checkpoint's kind in words (``checkpoints.checkpoint_kind``), for the messages that name it.
_KINDS = {"A": "an A (audio generator)", "M": "an M (motion generator)", "T": "a T (transcriber)", None: "not a model"}


def _checkpoint(name: str, path: Any, kind: str) -> Path:
    """The file exists, the safe loader accepts it, and it is an ``kind`` ("A" or "M") checkpoint."""
    from violin_lightning import checkpoints

    p = _file(name, path, f"{kind} checkpoint")
    found = checkpoints.checkpoint_kind(checkpoints.read_checkpoint(p, f"{kind} checkpoint ({name})"))
    if found != kind:
        raise InputError(f"{name}: {p} is {_KINDS[found]} checkpoint, not {_KINDS[kind].split(' (')[0]} checkpoint")
    return p


def _writable_dir(name: str, path: Any) -> None:
    """``path`` can be created (or is a folder) and its nearest existing parent is writable."""
    p = Path(str(path))
    if p.exists() and not p.is_dir():
        raise InputError(f"{name}: {p} exists and is not a folder")
    q = p
    while not q.exists():
        q = q.parent
    if not q.is_dir():
        raise InputError(f"{name}: {p} cannot be created: {q} is a file")
    if not os.access(q, os.W_OK | os.X_OK):
        raise InputError(f"{name}: {p} cannot be created: {q} is not writable")


# --- data and models ----------------------------------------------------------------------------


def check_data(data: DictConfig) -> None:
    """The data module's settings (``data.*``)."""
    _number("data.fps", data.fps, integer=True, low=1)
    _number("data.window", data.window, integer=True, low=1)
    _number("data.hop", data.get("hop"), integer=True, low=1, allow_none=True)
    _number("data.n_prev", data.n_prev, integer=True, low=0)
    _number("data.batch_size", data.batch_size, integer=True, low=1)
    _number("data.n_mels", data.n_mels, integer=True, low=1)
    _number("data.sample_rate", data.sample_rate, integer=True, low=1)
    _number("data.num_workers", data.get("num_workers", 0), integer=True, low=0)
    _number("data.pitch_min", data.pitch_min, integer=True, low=0, high=127)
    _number("data.pitch_max", data.pitch_max, integer=True, low=data.pitch_min, high=127)
    for k in ("val_fraction", "test_fraction"):
        _number(f"data.{k}", data.get(k, 0.15), low=0, high=1, high_open=True)
    _number("data.renderings", data.get("renderings", 0), integer=True, low=0)
    _number("data.renderings_seed", data.get("renderings_seed", 0), integer=True, low=0)
    _number("data.plain_share", data.get("plain_share", 0.25), low=0, high=1)
    _number("data.prepare_workers", data.get("prepare_workers", 1), integer=True, low=1)
    if data.n_prev >= data.window:
        raise InputError(f"data.window ({data.window}) must be longer than data.n_prev ({data.n_prev}) frames")
    if data.get("source", "synthetic") == "takes" and data.get("data_dir") is None:
        raise InputError("data.data_dir=... is required: data=takes reads the recorded takes in that folder")
    root = Path(str(data.data_dir))
    if data.get("source", "synthetic") == "takes":
        if not root.is_dir():
            raise InputError(f"data.data_dir: {root} does not exist (data=takes reads recorded takes; "
                             f"nothing is synthesised)")
        if not any(p for p in root.rglob("meta.json") if not p.parent.name.startswith(".")):
            raise InputError(f"data.data_dir: {root} holds no takes (no <take>/meta.json; see the README, 'Takes')")


def check_model(model: DictConfig, task: str) -> None:
    """The model's settings (``model.*``) of A (``task="a"``) or M (``"m"``)."""
    for k in ("d_model", "n_heads", "d_ff", "n_enc"):
        _number(f"model.{k}", model[k], integer=True, low=1)
    _number("model.n_dec", model.n_dec, integer=True, low=0)
    if model.d_model % model.n_heads:
        raise InputError(f"model.d_model ({model.d_model}) must be divisible by model.n_heads ({model.n_heads})")
    _number("model.dropout", model.get("dropout", 0.0), low=0, high=1, high_open=True)
    _number("model.lr", model.lr, low=0, low_open=True)
    _number("model.weight_decay", model.get("weight_decay", 0.0), low=0)
    _number("model.warmup_steps", model.get("warmup_steps", 0), integer=True, low=0)
    if task == "m":
        _number("model.timesteps", model.timesteps, integer=True, low=1)
        _number("model.n_performers", model.n_performers, integer=True, low=1)
        _number("model.lambda_ard", model.lambda_ard, low=0)  # "model.lambda_ard must be >= 0"
        _number("model.val_sampler_steps", model.get("val_sampler_steps", 50), integer=True, low=1,
                high=model.timesteps)  # fmt: skip
        _loss_weights(model.get("loss_weights"))
    if task in ("a", "t"):
        _number("model.attn_window", model.get("attn_window"), integer=True, low=0, allow_none=True)
        # the trunk's options (models/components/skip_transformer.py, dropout.py), named as the config names them
        _choice("model.attention", model.get("attention", "masked"), ("masked", "banded"))
        _choice("model.dropout_kind", model.get("dropout_kind", "torch"), ("torch", "bytes"))
        if model.get("attention", "masked") == "banded" and model.get("attn_window") is None:
            raise InputError("model.attention=banded needs model.attn_window (the band's half-width in frames)")


def _loss_weights(weights: Any) -> None:
    """``model.loss_weights``: a mapping of the named loss terms of M to weights >= 0."""
    from violin_lightning.models.motion.losses import LOSS_TERMS, parse_loss_weights

    if weights is None:
        return
    if not OmegaConf.is_dict(weights) and not isinstance(weights, dict):
        raise InputError(f"model.loss_weights must be a mapping of loss terms to weights ({', '.join(LOSS_TERMS)}), "
                         f"got {weights!r}")  # fmt: skip
    try:
        parse_loss_weights(weights)  # the module's own check: known terms, finite weights >= 0
    except ValueError as err:
        raise InputError(f"model.{err}") from None


def check_train(cfg: DictConfig) -> None:
    """``violin-train-a`` / ``violin-train-m``: data, model, schedule, the resume checkpoint and (for M)
    the A it needs."""
    task = str(cfg.task_name)
    check_data(cfg.data)
    check_model(cfg.model, task)
    _number("trainer.max_steps", cfg.trainer.max_steps, integer=True, low=1)
    _ranks(cfg.trainer, cfg.data)
    vci = cfg.trainer.get("val_check_interval")
    if isinstance(vci, int):
        _number("trainer.val_check_interval", vci, integer=True, low=1)
    _bool("test", cfg.get("test", False))
    if cfg.get("ckpt_path"):
        from violin_lightning import checkpoints

        path = _file("ckpt_path", cfg.ckpt_path, "checkpoint")
        found = checkpoints.checkpoint_kind(checkpoints.read_resume_checkpoint(path, "ckpt_path"))
        want = {"a": "A", "m": "M", "t": "T"}.get(task)
        if want and found != want:
            raise InputError(f"ckpt_path: {path} is {_KINDS[found]} checkpoint; violin-train-{task} resumes "
                             f"{_KINDS[want].split(' (')[0]} checkpoint (its run's checkpoints/last.ckpt)")  # fmt: skip
    if task == "m":
        two = (cfg.get("callbacks") or {}).get("two_phase") or {}
        needs_a = bool(cfg.model.compute_ard) or float(cfg.model.lambda_ard) > 0
        if needs_a:
            if not cfg.model.get("a_checkpoint"):
                raise InputError("model.a_checkpoint is not set, and M needs A (compute_ard or lambda_ard > 0); "
                                 "train A first with `make train-a`")  # fmt: skip
            if not Path(str(cfg.model.a_checkpoint)).is_file():
                raise InputError(f"model.a_checkpoint: A checkpoint {cfg.model.a_checkpoint} does not exist; train A "
                                 "first with `make train-a`, or run with "
                                 "model.compute_ard=false model.lambda_ard=0")  # fmt: skip
            _checkpoint("model.a_checkpoint", cfg.model.a_checkpoint, "A")
        if two and two.get("switch_step") is not None:
            _number("callbacks.two_phase.switch_step", two.switch_step, integer=True, low=0)


def _ranks(trainer: DictConfig, data: DictConfig) -> None:
    """When the processes can be counted before any starts (``trainer.devices`` an integer): the global
    batch divides over them and the accumulation, as the data module would require in every process
    once they have started (:class:`~violin_lightning.data.datamodule.Partition`)."""
    devices, nodes = trainer.get("devices", 1), trainer.get("num_nodes", 1)
    acc = trainer.get("accumulate_grad_batches", 1)
    if isinstance(devices, bool) or not isinstance(devices, int) or devices < 1:
        return  # "auto", -1 or a list: counted by Lightning
    _number("trainer.num_nodes", nodes, integer=True, low=1)
    _number("trainer.accumulate_grad_batches", acc, integer=True, low=1)
    parts = devices * nodes * acc
    if data.batch_size % parts:
        raise InputError(f"data.batch_size={data.batch_size} is the global batch and must divide "
                         f"over the ranks and the "
                         f"gradient accumulation: trainer.devices={devices} x trainer.num_nodes={nodes} x "
                         f"trainer.accumulate_grad_batches={acc} = {parts} does not divide it")  # fmt: skip


# --- evaluation and generation ------------------------------------------------------------------


def _sampling(cfg: DictConfig, timesteps: int | None = None) -> None:
    from violin_lightning.models.diffusion import SAMPLERS

    _choice("sampler", cfg.sampler, SAMPLERS)
    _number("steps", cfg.steps, integer=True, low=1, high=timesteps)
    _number("eta", cfg.eta, low=0, high=1)
    _number("seed", cfg.get("seed", 0), integer=True, low=0)


def check_evaluate(cfg: DictConfig) -> None:
    """``violin-evaluate``: sampling options, window count, seeds, the checkpoints and the data."""
    from violin_lightning.arms import resolve_arms

    _sampling(cfg)
    _number("n_windows", cfg.get("n_windows"), integer=True, low=1, allow_none=True)
    seeds = cfg.seeds if OmegaConf.is_list(cfg.seeds) else [cfg.seeds]
    if not seeds:
        raise InputError("seeds must hold at least one seed, got []")
    for s in seeds:
        _number("seeds", s, integer=True, low=0)
    _device("device", cfg.device)
    _choice("guide_context", cfg.get("guide_context", "take"), ("take", "window"))
    _choice("split", cfg.get("split", "test"), ("test", "val"))
    from violin_lightning.models.rigid import SKELETONS

    _choice("skeleton", cfg.get("skeleton", "raw"), SKELETONS)
    _number("smooth", cfg.get("smooth", 0.0), low=0)
    check_data(cfg.data)
    _choice("protocol", cfg.get("protocol", "windows"), ("windows", "takes"))
    _choice("measures", cfg.get("measures", "table1"), ("table1", "field"))
    if cfg.get("measures", "table1") == "field" and cfg.get("protocol", "windows") == "takes":
        raise InputError("measures=field scores the test windows: it needs protocol=windows, got protocol=takes")
    if cfg.get("protocol", "windows") == "takes":
        _check_takes(cfg, seeds)
        return
    arms = resolve_arms(cfg.ckpt)
    for name, spec in arms.items():
        if spec["ckpt"] != "mean":
            _checkpoint(f"ckpt ({name})", spec["ckpt"], "M")
        _guide(f"ckpt ({name}): guide", spec["guide"])
        if spec.get("skeleton") is not None:
            _choice(f"ckpt ({name}): skeleton", spec["skeleton"], SKELETONS)
        if spec.get("smooth") is not None:
            _number(f"ckpt ({name}): smooth", spec["smooth"], low=0)
    if any((s["guide"] or {}).get("source", "t") == "t" for s in arms.values() if s["guide"]):
        _checkpoint("t_ckpt", cfg.t_ckpt, "T")
    for key in ("a_ckpt", "judge_a_ckpt"):
        if cfg.get(key):
            _checkpoint(key, cfg[key], "A")
    _writable_dir("out", Path(str(cfg.out)).parent)


def _check_takes(cfg: DictConfig, seeds) -> None:
    """``violin-evaluate protocol=takes``: one M checkpoint, one seed, the guide sources and the long-form joins."""
    from violin_lightning.models.guidance import SOURCES
    from violin_lightning.models.motion.longform import MODES
    from violin_lightning.models.motion.sampler import CHAIN_JOINS

    if len(seeds) != 1:
        raise InputError(f"protocol=takes scores one seed, got seeds={list(seeds)}")
    if not isinstance(cfg.ckpt, str):
        raise InputError("protocol=takes evaluates one M checkpoint: pass ckpt=<path>, not a mapping of rows")
    _checkpoint("ckpt", cfg.ckpt, "M")
    opts = cfg.takes
    guides = list(opts.guides) if OmegaConf.is_list(opts.guides) else [opts.guides]
    if not guides:
        raise InputError("takes.guides must name at least one guide source, got []")
    for g in guides:
        _choice("takes.guides", g, ("none", *SOURCES))
    if "t" in guides:
        _checkpoint("t_ckpt", cfg.t_ckpt, "T")
    _choice("takes.mode", opts.mode, MODES)
    _number("takes.blend", opts.blend, low=0, high=0.5, allow_none=True)
    _number("takes.overlap", opts.overlap, low=0, low_open=True, high=0.5, allow_none=True)
    if opts.inpaint_join is not None:
        _choice("takes.inpaint_join", opts.inpaint_join, CHAIN_JOINS)
    _writable_dir("out", Path(str(cfg.out)).parent)


def _guide(name: str, spec: Any) -> None:
    """A guide's settings: ``{source, mode, rows}`` (see :mod:`violin_lightning.models.guidance`)."""
    from violin_lightning.data.guide import TARGET_ROWS
    from violin_lightning.models.guidance import MODES, SOURCES

    if not spec:
        return
    extra = set(spec) - {"source", "mode", "rows", "weight"}
    if extra:
        raise InputError(f"{name}: unknown settings {sorted(extra)} (known: source, mode, rows, weight)")
    _number(f"{name}.weight", spec.get("weight", 1.0), low=0)
    _choice(f"{name}.source", spec.get("source", "t"), SOURCES)
    _choice(f"{name}.mode", spec.get("mode", "constrain"), MODES)
    _choice(f"{name}.rows", spec.get("rows", "hands"), TARGET_ROWS)


def check_compatible(m, data: Any, what: str) -> None:
    """M (loaded) against the data it is evaluated on: fps, window, pitch range, prefix, mel bins and
    the number of performers (``data``: the data config or a set-up data module). Names both values."""
    hp = m.hparams

    def theirs(key: str):
        if isinstance(data, DictConfig):
            return data.get(key)
        if key == "n_mels":
            return getattr(data, "feature_cfg", {}).get("n_mels")
        return getattr(data, key, None)

    window = (getattr(m, "data_hparams", None) or {}).get("window")
    for key, mine in (("fps", hp.fps), ("pitch_min", hp.pitch_min), ("pitch_max", hp.pitch_max),
                      ("n_prev", hp.n_prev), ("n_mels", hp.n_mels), ("window", window)):  # fmt: skip
        other = theirs(key)
        if mine is not None and other is not None and abs(float(mine) - float(other)) > 1e-6:
            raise InputError(f"{what} was trained with {key}={mine:g} but the data has {key}={other:g}")
    if not isinstance(data, DictConfig) and int(data.n_performers) != int(hp.n_performers):
        raise InputError(f"{what} knows {hp.n_performers} performers but the data has {data.n_performers}")


def _device(name: str, device: Any) -> None:
    from violin_lightning import checkpoints

    try:
        checkpoints.resolve_device(str(device))
    except InputError as err:
        raise InputError(f"{name}: {err}") from None


def check_generate_options(sampler: str, steps: Any, eta: Any, mode: str, overlap: Any, performer: Any, window: Any,
                           batch_windows: Any, camera: str, seed: Any = 0, guide: str = "none",
                           guide_mode: str = "constrain", guide_rows: str = "hands", skeleton: str = "planted",
                           blend: Any = 0, smooth: Any = 0, inpaint_join: str = "fuse") -> None:  # fmt: skip
    """The sampling, long-form and preview options of ``violin-generate`` (also checked when
    :func:`violin_lightning.generation.generate` is called from Python)."""
    from violin_lightning.models.diffusion import SAMPLERS
    from violin_lightning.models.motion.longform import MODES

    _choice("sampler", sampler, SAMPLERS)
    _number("steps", steps, integer=True, low=1)
    _number("eta", eta, low=0, high=1)  # DDIM: 0 deterministic, 1 DDPM's variance; above 1 the step's noise outgrows it
    _number("seed", seed, integer=True, low=0)
    _choice("mode", mode, MODES)
    _number("overlap", overlap, low=0, low_open=True, high=0.5)
    _number("blend", blend, low=0, high=0.5)
    _number("performer", performer, integer=True, low=0)
    _number("window", window, integer=True, low=1, allow_none=True)
    _number("batch_windows", batch_windows, integer=True, low=1)
    _choice("camera", camera, CAMERAS)
    _choice("guide", guide, ("t", "tracker", "midi", "none"))
    _guide("guide", {"mode": guide_mode, "rows": guide_rows})
    from violin_lightning.models.rigid import SKELETONS

    _choice("skeleton", skeleton, SKELETONS)
    _number("smooth", smooth, low=0)
    from violin_lightning.models.motion.sampler import CHAIN_JOINS

    _choice("inpaint_join", inpaint_join, CHAIN_JOINS)


def check_animation_options(formats: Any, rig: Any, root: Any, export_fps: Any) -> tuple[str, ...]:
    """``violin-generate``'s writers (``formats``: a name or a list of names), the BVH's ``rig`` preset (or
    None), ``root`` and ``export_fps`` (None: the motion's); returns the formats as a tuple, ``npz`` first."""
    from violin_lightning.animation import FORMATS, RIGS, ROOTS

    names = [formats] if isinstance(formats, str) else list(formats) if OmegaConf.is_list(formats) or isinstance(
        formats, (list, tuple)) else None  # fmt: skip
    if names is None:
        raise InputError(f"formats must be a list of {', '.join(FORMATS)}; got {formats!r}")
    for f in names:
        if f not in FORMATS:
            raise InputError(f"formats: unknown format {f!r}; the formats are {', '.join(FORMATS)}")
    if rig is not None:
        _choice("rig", rig, tuple(RIGS))
    _choice("root", root, ROOTS)
    _number("export_fps", export_fps, low=0, low_open=True, allow_none=True)
    if export_fps is not None and ({"c3d", "trc"} & set(names)) and float(export_fps) != round(float(export_fps)):
        raise InputError(f"export_fps must be a whole number of frames per second for C3D and TRC, got {export_fps!r}")
    return ("npz", *dict.fromkeys(f for f in names if f != "npz"))


def check_generate(cfg: DictConfig) -> None:
    """``violin-generate``: the audio file, the checkpoints, the options and the output folder."""
    if OmegaConf.is_missing(cfg, "audio") or not cfg.audio:
        raise InputError("audio=... is required: the audio file to generate motion for (quote a path with spaces: "
                         "\"audio='my take.wav'\")")
    _file("audio", cfg.audio, "audio file")
    _checkpoint("ckpt", cfg.ckpt, "M")
    if cfg.get("a_ckpt"):
        _checkpoint("a_ckpt", cfg.a_ckpt, "A")
    check_generate_options(cfg.sampler, cfg.steps, cfg.eta, cfg.mode, cfg.overlap, cfg.performer, cfg.get("window"),
                           cfg.batch_windows, cfg.camera, cfg.get("seed", 0), cfg.guide, cfg.guide_mode, cfg.guide_rows,
                           cfg.get("skeleton", "planted"), cfg.get("blend", 0), cfg.get("smooth", 0),
                           cfg.get("inpaint_join", "fuse"))  # fmt: skip
    check_animation_options(cfg.get("formats", ["npz", "bvh"]), cfg.get("rig"), cfg.get("root", "keep"),
                            cfg.get("export_fps"))
    if cfg.guide == "midi":
        if not cfg.get("guide_midi"):
            raise InputError("guide=midi needs guide_midi=<a MIDI file of the notes the audio plays>")
        _file("guide_midi", cfg.guide_midi, "MIDI file")
    if cfg.guide == "t":
        if not cfg.get("t_ckpt") or not Path(str(cfg.t_ckpt)).is_file():
            raise InputError(f"t_ckpt: T checkpoint {cfg.get('t_ckpt')} does not exist; train T with `make train-t`, "
                             "or generate with guide=tracker (no training) or guide=none (unguided)")  # fmt: skip
        _checkpoint("t_ckpt", cfg.t_ckpt, "T")
    _device("device", cfg.device)
    for key in ("overwrite", "video", "postfilter"):
        _bool(key, cfg.get(key, False))
    out = _out_path("out", cfg.out, "folder")
    _writable_dir("out", out)
    if out.is_dir() and any(out.iterdir()):
        if not cfg.overwrite:
            raise InputError(f"out: output folder {out} exists and is not empty; choose another "
                             f"out=... or overwrite=true")
        inputs = {"the current folder": Path.cwd(), "the audio file": cfg.audio, "the M checkpoint": cfg.ckpt,
                  "the A checkpoint": cfg.get("a_ckpt"),
                  "the T checkpoint": cfg.get("t_ckpt") if cfg.guide == "t" else None,
                  "the guide MIDI": cfg.get("guide_midi") if cfg.guide == "midi" else None}  # fmt: skip
        _not_replacing("out", out, inputs)


def _out_path(name: str, out: Any, what: str) -> Path:
    """``out`` as a path; an empty one (which would name the current folder) is refused."""
    if out is None or not str(out).strip():
        raise InputError(f"{name} must name the output {what}, got {'' if out is None else str(out)!r}")
    return Path(str(out))


def _not_replacing(name: str, out: Path, inputs: dict) -> None:
    """``overwrite=true`` replaces ``out`` whole: refused when ``out`` is, or holds, one of ``inputs``
    (``{what: path or None}``), the current folder among them."""
    target = out.resolve()
    for what, path in inputs.items():
        if path is None or not str(path):
            continue
        q = Path(str(path)).resolve()
        if q == target or target in q.parents:
            raise InputError(f"{name}: overwrite=true would replace {out}, which holds {what} ({path}); "
                             "choose another out=...")  # fmt: skip


def check_transcribe_options(source: Any, window: Any, fps: Any) -> None:
    """The options of ``violin-transcribe`` (also checked when :func:`violin_lightning.commands.transcribe.transcribe`
    is called from Python)."""
    _choice("source", source, ("t", "tracker"))
    _number("window", window, integer=True, low=1, allow_none=True)
    _number("fps", fps, low=0, low_open=True)


def check_midi_out(name: str, path: Any, overwrite: bool = False) -> None:
    """``path`` is a MIDI file to write: it ends in ``.mid`` or ``.midi``, it is not a folder, its folder
    can be created, and it does not exist unless ``overwrite``."""
    p = _out_path(name, path, "MIDI file")
    if p.is_dir():
        raise InputError(f"{name}: {p} is a folder; name the MIDI file to write")
    if p.suffix.lower() not in (".mid", ".midi"):
        raise InputError(f"{name}: {p} must end in .mid or .midi (a MIDI file is written)")
    q = p.parent
    while not q.exists():
        q = q.parent
    if not q.is_dir():
        raise InputError(f"{name}: {p} cannot be created: {q} is a file")
    _writable_dir(name, p.parent)
    if p.exists() and not overwrite:
        raise InputError(f"{name}: {p} exists; choose another out=... or overwrite=true")


def check_transcribe(cfg: DictConfig) -> None:
    """``violin-transcribe``: the audio file, the options, T's checkpoint (for ``source=t``) and the output file."""
    if OmegaConf.is_missing(cfg, "audio") or not cfg.audio:
        raise InputError("audio=... is required: the audio file to transcribe (quote a path with spaces: "
                         "\"audio='my take.wav'\")")  # fmt: skip
    _file("audio", cfg.audio, "audio file")
    check_transcribe_options(cfg.source, cfg.get("window"), cfg.get("fps", 30))
    if cfg.source == "t":
        if not cfg.get("t_ckpt") or not Path(str(cfg.t_ckpt)).is_file():
            raise InputError(f"t_ckpt: T checkpoint {cfg.get('t_ckpt')} does not exist; train T with `make train-t`, "
                             "or transcribe with source=tracker (no training)")  # fmt: skip
        _checkpoint("t_ckpt", cfg.t_ckpt, "T")
    _device("device", cfg.device)
    for key in ("overwrite", "progress"):
        _bool(key, cfg.get(key, False))
    check_midi_out("out", cfg.out, cfg.overwrite)
    if Path(str(cfg.out)).resolve() == Path(str(cfg.audio)).resolve():
        raise InputError(f"out: {cfg.out} is the audio file; choose another out=...")


#: The transcribers of ``make eval-transcription``'s table, in its column order.
TRANSCRIPTION_SOURCES = ("t", "tracker", "basic-pitch")


def check_eval_transcription(cfg: DictConfig) -> None:
    """``make eval-transcription`` (:mod:`violin_lightning.commands.eval_transcription`): the transcribers, the
    checkpoints, the conditions' settings, the data and the output folder."""
    from violin_lightning.data.randomise import DISTANCES, NOISE_KINDS, TIMBRES
    SOURCES = TRANSCRIPTION_SOURCES

    sources = list(cfg.sources) if OmegaConf.is_list(cfg.sources) else [cfg.sources]
    if not sources:
        raise InputError(f"sources must name at least one of {', '.join(SOURCES)}, got []")
    for s in sources:
        _choice("sources", s, SOURCES)
    if "t" in sources or cfg.motion:
        if not cfg.get("t_ckpt") or not Path(str(cfg.t_ckpt)).is_file():
            raise InputError(f"t_ckpt: T checkpoint {cfg.get('t_ckpt')} does not exist; train T with `make train-t`")
        _checkpoint("t_ckpt", cfg.t_ckpt, "T")
    if cfg.motion:
        if not Path(str(cfg.ckpt)).is_file():
            raise InputError(f"ckpt: M checkpoint {cfg.ckpt} does not exist; train M with `make demo`, or score the "
                             "transcriptions alone with motion=false")  # fmt: skip
        _checkpoint("ckpt", cfg.ckpt, "M")
    for key in ("motion", "progress"):
        _bool(key, cfg.get(key, False))
    _number("steps", cfg.steps, integer=True, low=1)
    _number("takes", cfg.get("takes"), integer=True, low=1, allow_none=True)
    _number("held_out_draws", cfg.held_out_draws, integer=True, low=0)
    for key in ("rooms", "noise_snr_db", "accompaniment_snr_db"):
        values = cfg[key] if OmegaConf.is_list(cfg[key]) else [cfg[key]]
        for v in values:
            _number(key, v, low=0 if key == "rooms" else None)
    for d in cfg.room_distances:
        _choice("room_distances", d, tuple(DISTANCES))
    _choice("noise_kind", cfg.noise_kind, NOISE_KINDS)
    _choice("accompaniment_timbre", cfg.accompaniment_timbre, TIMBRES)
    _choice("split", cfg.split, ("test", "val"))
    _device("device", cfg.device)
    check_data(cfg.data)
    _writable_dir("out", cfg.out)


def check_guide_mode(mode: str, m, what: str) -> None:
    """``condition`` feeds the guide to M as an input: only an M trained with ``guide_conditioning`` has one."""
    if mode == "condition" and not m.hparams.get("guide_conditioning"):
        raise InputError(f"guide_mode=condition: {what} was not trained with the guide as an input "
                         "(model.guide_conditioning); use constrain or snap")  # fmt: skip


def check_window(window: int, n_prev: int, what: str) -> None:
    """A generation window must hold more frames than the clean prefix."""
    if window <= n_prev:
        raise InputError(f"window={window} is too short for {what}: it must be longer than its "
                         f"{n_prev} previous frames")


def check_steps(sampler: str, steps: int, m: Any, what: str) -> None:
    """``steps`` must lie within the timesteps M was trained with, for either sampler (DDIM's steps, or
    the timesteps DDPM's chain is respaced to; ``steps = T`` is DDPM's full chain)."""
    T = int(m.hparams.timesteps)
    if not 1 <= int(steps) <= T:
        ddpm = f"; sampler=ddpm respaces them to steps (steps={T}: the full chain)" if sampler == "ddpm" else ""
        raise InputError(f"steps={steps} is outside 1..{T}, the diffusion timesteps {what} was trained with{ddpm}")


# --- the argparse commands ----------------------------------------------------------------------


def check_prepare(args: Any) -> None:
    """``violin-prepare``: the data folder and the feature settings."""
    root = Path(args.data_dir)
    if not root.is_dir():
        raise InputError(f"--data-dir: {root} does not exist or is not a folder")
    _number("--fps", args.fps, integer=True, low=1)
    _number("--sample-rate", args.sample_rate, integer=True, low=1)
    _number("--n-mels", args.n_mels, integer=True, low=1)
    _number("--n-fft", args.n_fft, integer=True, low=2, allow_none=True)
    _number("--fmin", args.fmin, low=0)
    _number("--fmax", args.fmax, low=args.fmin, low_open=True, allow_none=True)
    _number("--pitch-min", args.pitch_min, integer=True, low=0, high=127)
    _number("--pitch-max", args.pitch_max, integer=True, low=args.pitch_min, high=127)
    _number("--max-gap-frames", args.max_gap_frames, integer=True, low=0)
    _number("--max-fill-error-mm", getattr(args, "max_fill_error_mm", None), low=0, low_open=True, allow_none=True)
    _number("--workers", args.workers, integer=True, low=1)
    for k in ("val_fraction", "test_fraction"):
        _number(f"--{k.replace('_', '-')}", getattr(args, k), low=0, high=1, high_open=True)
    if args.val_fraction + args.test_fraction >= 1:
        raise InputError(f"--val-fraction + --test-fraction must be < 1, got "
                         f"{args.val_fraction + args.test_fraction:g}")
    if args.split_file:
        _file("--split-file", args.split_file, "split file")
    _mel_filters("--n-mels", args.n_mels, args.sample_rate, args.fps, args.n_fft, args.fmin, args.fmax)


def _mel_filters(name: str, n_mels: int, sample_rate: int, fps: float, n_fft: int | None, fmin: float,
                 fmax: float | None) -> None:  # fmt: skip
    """Every one of the ``n_mels`` mel filters must cover an STFT bin: more bands than the spectrum
    resolves leave empty (all-zero, so constant) feature rows."""
    import warnings

    import librosa
    import numpy as np

    from violin_lightning.data.features import default_n_fft, feature_sample_rate

    try:
        rate = feature_sample_rate(sample_rate, fps, sample_rate)
    except ValueError as err:
        raise InputError(f"--sample-rate: {err}") from None
    nfft = int(n_fft) if n_fft else default_n_fft(rate // int(fps))

    def empty(n: int) -> int:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # librosa's own "empty filters" warning: counted here instead
            basis = librosa.filters.mel(sr=rate, n_fft=nfft, n_mels=n, fmin=fmin, fmax=fmax)
        return int((basis.max(axis=1) <= 0).sum())

    bad = empty(int(n_mels))
    if bad:
        lo, hi = 1, int(n_mels)  # the most bands with none empty: empty() grows with n
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if empty(mid) == 0 else (lo, mid - 1)
        raise InputError(f"{name} {n_mels}: {bad} of the mel filters would be empty at {rate} Hz with n_fft {nfft} "
                         f"({nfft // 2 + 1} frequency bins); at most {lo} bands here")  # fmt: skip


def check_import(args: Any) -> None:
    """``violin-import``: the output folder and the numeric options (the recordings themselves are
    checked as they are read)."""
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file; name the folder the takes are written to")
    _writable_dir("--out", out)
    _number("--fps", args.fps, integer=True, low=1)
    _number("--max-gap-frames", args.max_gap_frames, integer=True, low=0)
    _number("--max-fill-error-mm", getattr(args, "max_fill_error_mm", None), low=0, low_open=True, allow_none=True)
    _number("--lowpass-hz", args.lowpass_hz, low=0)
    _number("--max-residual-mm", args.max_residual_mm, low=0, low_open=True, allow_none=True)
    _number("--max-offset-s", args.max_offset_s, low=0)
    for k in ("offset_midi", "drift_midi_ppm", "offset_mocap", "drift_mocap_ppm"):
        _number(f"--{k.replace('_', '-')}", getattr(args, k), allow_none=True)


def check_synth(args: Any) -> None:
    """``violin-synth``: sizes, rates and the output folder."""
    _number("--performers", args.performers, integer=True, low=1)
    _number("--pieces", args.pieces, integer=True, low=1)
    _number("--seconds", args.seconds, low=0, low_open=True)
    _number("--fps", args.fps, integer=True, low=1)
    _number("--sample-rate", args.sample_rate, integer=True, low=1)
    _number("--workers", args.workers, integer=True, low=1)
    _writable_dir("out_dir", args.out_dir)
