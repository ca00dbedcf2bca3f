"""``violin-generate``: an audio file and an M checkpoint in, a violinist playing it out.

:func:`generate` does the work; :func:`main` is the thin Hydra entry point (``conf/generate.yaml``)::

    violin-generate audio="my take.flac" ckpt=runs/m/latest.ckpt performer=2 steps=50 mode=inpaint

**Input.** Any file librosa reads (WAV, FLAC, OGG, MP3 where a decoder exists), any sample rate,
mono or stereo (channels are averaged). The log-mel is computed exactly as training computed it:
:func:`violin_lightning.data.features.mel_spectrogram` with the feature config of M's training data
(sample rate, n_fft, fmin, fmax, n_mels, fps), read from the checkpoint (Lightning's
``datamodule_hyper_parameters`` or a ``feature_config`` entry) or else from the training run's
resolved ``config.yaml`` beside the checkpoint (``train.py`` writes it to the run dir, the checkpoints
are in ``<run>/checkpoints/``). The window length (frames) comes from the same place.

**Long form.** The piece is cut into windows of M's training length ``W``:

* ``mode="autoregressive"`` (the paper's ``x_prev``): windows follow each other without overlap;
  each is conditioned on the last ``n_prev`` (4) frames the previous window generated; the first has
  ``prev_mask`` False. Sequential, one window per call.
* ``mode="inpaint"`` (EDGE/ELGAR style): windows overlap by ``O = round(overlap · W)`` frames
  (``0 < overlap <= 0.5``). All windows of a round are sampled jointly in one batch: at every
  denoising step the first ``O`` frames of window ``k`` are set to the current x0 estimate of the last
  ``O`` frames of window ``k−1`` (x0 replacement), and window ``k``'s clean prefix is window ``k−1``'s
  estimate of the ``n_prev`` frames before it. The first window of a later round is constrained the
  same way to the finished previous round (``constraint=(mask, value)``). The output cross-fades over
  each overlap with a raised cosine from window ``k−1``'s frames to window ``k``'s own (unconstrained)
  prediction, so both ends of the blend join the adjacent frames continuously.
* A piece shorter than a window (or the end of a piece) is padded with silent mel frames that are
  masked out (``mask`` False) and trimmed afterwards. At least ``n_prev`` (4) frames are required.

**Outputs** (written to a temporary sibling folder that is renamed to ``out_dir`` at the end, so a
failure never leaves a folder that looks complete): ``motion.npz`` and ``motion.bvh``
(:mod:`violin_lightning.export`), ``preview.mp4`` (skeleton, violin and bow from a fixed camera, the
input audio muxed in; needs ``ffmpeg``, otherwise a ``preview.png`` contact sheet and a message),
``preview_frame.png`` (one frame), and ``replay.wav`` / ``replay.mid``: the MIDI that A reads from the
generated motion (:func:`violin_lightning.metrics.notes.rolls_to_notes`), sonified with
:func:`violin_lightning.data.audio.render_violin`, so one can hear whether the motion plays the music.
"""

from __future__ import annotations

import inspect
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from violin_lightning import skeleton as sk

MODES = ("autoregressive", "inpaint")
SAMPLERS = ("ddim", "ddpm")
#: Peak amplitude below which the input counts as silent.
SILENCE_PEAK = 1e-4
REPLAY_SAMPLE_RATE = 24000


class GenerateError(RuntimeError):
    """Bad input to generation (audio file, checkpoint, options); the message names the file."""


# ----------------------------------------------------------------------------------- the model


@dataclass
class ModelSpec:
    """What generation needs to know about M's training data."""

    fps: float
    window: int
    n_prev: int
    n_mels: int
    n_performers: int
    features: dict  # sample_rate, n_fft, fmin, fmax (mel_spectrogram's arguments)
    source: str  # where the feature config came from
    a_checkpoint: str | None = None
    a_sha256: str | None = None


def _torch_load(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # not a checkpoint at all, or one with foreign pickled objects
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=False)
        except Exception:
            raise GenerateError(f"checkpoint {path} could not be read as a PyTorch checkpoint ({err})") from err
        return ckpt


def _run_config_data(ckpt_path: Path) -> dict | None:
    """The ``data`` node of the training run's resolved ``config.yaml`` next to the checkpoint."""
    from omegaconf import OmegaConf

    real = ckpt_path.resolve()
    for cand in (real.parent / "config.yaml", real.parent.parent / "config.yaml"):
        if cand.is_file():
            try:
                cfg = OmegaConf.load(cand)
                data = cfg.get("data")
                if data is not None:
                    return dict(OmegaConf.to_container(data, resolve=False)) | {"_from": str(cand)}
            except Exception:  # an unrelated config.yaml: fall through to the defaults
                continue
    return None


def _feature_spec(ckpt: dict, path: Path, hp: dict, window: int | None) -> tuple[dict, int, str]:
    from violin_lightning.data import cache

    found, source = None, None
    for key in ("feature_config", "datamodule_hyper_parameters", "data_config"):
        node = ckpt.get(key)
        if isinstance(node, dict) and ("sample_rate" in node or "window" in node):
            found, source = dict(node), f"checkpoint entry '{key}'"
            break
    if found is None:
        found = _run_config_data(path)
        if found is not None:
            source = f"training config {found.pop('_from')}"
    if found is None:
        found, source = {}, "defaults"
        warnings.warn(
            f"{path}: no feature config in the checkpoint and no training config.yaml beside it; using the "
            f"data defaults ({cache.DEFAULT_FEATURES['sample_rate']} Hz, n_fft auto, fmin 30 Hz, window "
            "480 frames): pass window=... if M was trained on other windows",
            stacklevel=3,
        )
    feats = {k: found.get(k, cache.DEFAULT_FEATURES[k]) for k in ("sample_rate", "n_fft", "fmin", "fmax")}
    for k, mine in (("fps", hp["fps"]), ("n_mels", hp["n_mels"])):
        theirs = found.get(k)
        if theirs is not None and abs(float(theirs) - float(mine)) > 1e-6:
            raise GenerateError(f"checkpoint {path}: M has {k}={mine} but its data config ({source}) has {theirs}")
    win = int(window) if window else int(found.get("window") or 480)
    return feats, win, source


def load_model(ckpt: os.PathLike | str, device: str | torch.device = "cpu", window: int | None = None):
    """Load M from ``ckpt`` for sampling: ``(MotionDiffusionModule in eval mode on device, ModelSpec)``.

    Raises :class:`GenerateError` naming the file when it is missing, unreadable, not an M checkpoint
    (an A checkpoint is recognised and named as such), or holds no normalisation statistics."""
    from violin_lightning.models.motion_diffusion import A_REF_KEY, MotionDiffusionModule

    path = Path(ckpt)
    if not path.is_file():
        raise GenerateError(f"M checkpoint {path} does not exist (train M with `make train-m`, or pass ckpt=...)")
    data = _torch_load(path)
    if not isinstance(data, dict):
        raise GenerateError(f"{path} is not an M (MotionDiffusionModule) checkpoint: it holds a {type(data).__name__}")
    from violin_lightning.models.audio_generator import CHECKPOINT_KEY as A_KEY

    if A_KEY in data:
        raise GenerateError(
            f"{path} is an A (AudioGeneratorModule) checkpoint, not an M checkpoint; pass it as a_ckpt=... "
            "and an M checkpoint as ckpt=..."
        )
    hp = data.get("hyper_parameters")
    sd = data.get("state_dict")
    need = {"n_prev", "n_mels", "timesteps", "n_performers", "fps"}
    if (
        not isinstance(hp, dict)
        or not isinstance(sd, dict)
        or not need <= set(hp)
        or "motion_normalizer.mean" not in sd
        or not any(k.startswith("net.") for k in sd)
    ):
        raise GenerateError(
            f"{path} is not an M (MotionDiffusionModule) checkpoint: it lacks M's hyperparameters "
            f"({sorted(need)}) or its network/normaliser weights"
        )
    accepted = set(inspect.signature(MotionDiffusionModule.__init__).parameters) - {"self"}
    kwargs = {k: v for k, v in hp.items() if k in accepted}
    kwargs["oracle_measures"] = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = MotionDiffusionModule(**kwargs)
    model.on_load_checkpoint(data)
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as err:
        raise GenerateError(f"M checkpoint {path} does not match MotionDiffusionModule: {err}") from err
    if not bool(model.motion_normalizer.initialized) or not bool(model.mel_normalizer.initialized):
        raise GenerateError(f"M checkpoint {path} holds no normalisation statistics (was it saved before fit?)")
    feats, win, source = _feature_spec(data, path, dict(hp), window)
    if win < 1:
        raise GenerateError(f"window must be >= 1 frame, got {win}")
    ref = data.get(A_REF_KEY) or {}
    spec = ModelSpec(
        fps=float(hp["fps"]), window=win, n_prev=int(hp["n_prev"]), n_mels=int(hp["n_mels"]),
        n_performers=int(hp["n_performers"]), features=feats, source=source,
        a_checkpoint=ref.get("path") or model.hparams.get("a_checkpoint"),
        a_sha256=ref.get("sha256") or model.hparams.get("a_sha256"),
    )  # fmt: skip
    model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model, spec


def resolve_device(device: str) -> torch.device:
    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise GenerateError(f"device {device!r} was asked for but CUDA is not available")
    return dev


# ----------------------------------------------------------------------------------- audio


def load_audio(path: os.PathLike | str) -> tuple[np.ndarray, int]:
    """``(audio [S] or [S, C] float32, sample_rate)`` of any file librosa reads, at its own rate.
    :class:`GenerateError` names the file when it is missing, unreadable, empty or not finite."""
    import librosa

    path = Path(path)
    if not path.exists():
        raise GenerateError(f"audio file {path} does not exist")
    if not path.is_file():
        raise GenerateError(f"audio path {path} is not a file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # librosa's audioread fallback warning
            y, sr = librosa.load(str(path), sr=None, mono=False)
    except Exception as err:
        raise GenerateError(f"audio file {path} could not be read ({type(err).__name__}: {err})") from err
    y = np.asarray(y, dtype=np.float32)
    if y.ndim == 2:
        y = y.T  # librosa [C, S] -> soundfile layout [S, C]
    if y.size == 0:
        raise GenerateError(f"audio file {path} has no samples")
    if not np.isfinite(y).all():
        raise GenerateError(f"audio file {path} holds non-finite samples")
    return y, int(sr)


def audio_mel(audio: np.ndarray, sr: int, spec: ModelSpec, what: str = "audio") -> np.ndarray:
    """Log-mel ``[F, n_mels]`` at M's fps with M's training feature config; F >= n_prev required."""
    from violin_lightning.data import features

    mel = features.mel_spectrogram(
        audio, sr, spec.fps, n_mels=spec.n_mels, target_sr=spec.features["sample_rate"],
        n_fft=spec.features["n_fft"], fmin=spec.features["fmin"], fmax=spec.features["fmax"],
    )  # fmt: skip
    need = max(spec.n_prev, 4)
    if mel.shape[0] < need:
        dur = (audio.shape[0] / sr) if audio.ndim else 0.0
        raise GenerateError(
            f"{what} is {dur * 1000:.1f} ms long, {mel.shape[0]} frames at {spec.fps:g} fps; at least {need} "
            f"frames ({1000 * need / spec.fps:.0f} ms) are needed"
        )
    return mel


# ----------------------------------------------------------------------------------- sampling


class MotionSampler:
    """Samples windows with M: ``sampler(mel [B,W,n_mels], performer [B], prev, prev_mask, mask,
    constraint, chain, generator) -> (x0, x0_free)``, both ``[B, W, 77, 3]`` (violin-local, metres).

    ``chain = O > 0`` ties the windows of the batch (EDGE): at every step window ``b``'s first ``O``
    frames take window ``b−1``'s estimate of its last ``O`` frames and its clean prefix is window
    ``b−1``'s estimate of the ``n_prev`` frames before those (``prev`` / ``prev_mask`` then apply to
    window 0 only). ``constraint = (mask, value)`` imposes known frames (metres) at every step.
    ``x0_free`` is the network's last prediction before anything was imposed.
    ``on_step`` is called once per network evaluation (progress)."""

    def __init__(self, model, steps: int = 50, sampler: str = "ddim", eta: float = 0.0) -> None:
        self.model = model
        self.steps, self.sampler, self.eta = int(steps), str(sampler), float(eta)
        self.n_prev = int(model.hparams.n_prev)
        self.on_step: Callable[[], None] | None = None

    @property
    def evaluations(self) -> int:
        """Network evaluations per call (the progress bar's unit)."""
        T = int(self.model.hparams.timesteps)
        return T if self.sampler == "ddpm" else len(self.model.diffusion.ddim_timesteps(self.steps))

    @torch.no_grad()
    def __call__(
        self,
        mel: Tensor,
        performer: Tensor,
        prev: Tensor | None = None,
        prev_mask: Tensor | None = None,
        mask: Tensor | None = None,
        constraint: tuple[Tensor, Tensor] | None = None,
        chain: int = 0,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        m = self.model
        dev, dtype = m.net.out.weight.device, m.net.out.weight.dtype
        B, W = mel.shape[:2]
        mn, xn = m.mel_normalizer, m.motion_normalizer
        mel_n = mn.normalize(mel.to(dev, dtype))
        performer = performer.to(dev)
        mask = None if mask is None else mask.to(dev)
        npv = self.n_prev
        if prev is None:
            prev_n = torch.zeros(B, npv, sk.N_ROWS, 3, device=dev, dtype=dtype)
            pmask = torch.zeros(B, npv, dtype=torch.bool, device=dev)
        else:
            prev_n = xn.normalize(prev.to(dev, dtype))
            pmask = (
                torch.ones(B, npv, dtype=torch.bool, device=dev) if prev_mask is None else prev_mask.to(dev).bool()
            )
        cons = None
        if constraint is not None:
            cmask, cval = constraint
            cons = (cmask.to(dev), xn.normalize(cval.to(dev, dtype)))
        ov = int(chain)
        if ov and not 0 < ov <= W // 2:
            raise ValueError(f"chain overlap must be in 1..{W // 2} frames for windows of {W}, got {ov}")
        H = W - ov
        state: dict[str, Tensor] = {}

        def model_fn(xt: Tensor, t: Tensor) -> Tensor:
            pv, pm = prev_n, pmask
            if ov and B > 1 and "x0" in state:
                # Clean prefix of window b: window b-1's current estimate of the frames before its start.
                lo = max(H - npv, 0)
                tail = state["x0"][:-1, lo:H]
                if tail.shape[1] < npv:
                    tail = torch.cat([prev_n[1:, : npv - tail.shape[1]], tail], dim=1)
                pv = torch.cat([prev_n[:1], tail], dim=0)
                pm = torch.cat([pmask[:1], torch.ones(B - 1, npv, dtype=torch.bool, device=dev)], dim=0)
            x0 = m.forward(xt, t, mel_n, performer, pv, pm, mask)
            state["free"] = x0
            if cons is not None:  # imposed here too, so the chain and the prefixes see it
                x0 = torch.where(cons[0], cons[1], x0)
            if ov and B > 1:
                x0 = x0.clone()
                x0[1:, :ov] = x0[:-1, H:]
            state["x0"] = x0
            if self.on_step is not None:
                self.on_step()
            return x0

        x0 = m.diffusion.sample(
            model_fn, (B, W, sk.N_ROWS, 3), sampler=self.sampler, steps=self.steps, eta=self.eta,
            generator=generator, constraint=cons, dtype=dtype,
        )  # fmt: skip
        return xn.denormalize(x0), xn.denormalize(state["free"])


def raised_cosine(n: int) -> np.ndarray:
    """Cross-fade weights ``[n]`` of the incoming window: ``0.5 − 0.5 cos(π (i + 0.5) / n)``, rising from
    near 0 to near 1 (the outgoing window gets ``1 − w``)."""
    i = np.arange(n, dtype=np.float64)
    return 0.5 - 0.5 * np.cos(np.pi * (i + 0.5) / max(n, 1))


@dataclass
class LongForm:
    """A long-form result: ``x [F, 77, 3]`` (violin-local, metres), window ``starts`` (frames), the
    frames where the output's source changes (``junctions``) and the cross-faded spans ``blends``."""

    x: np.ndarray
    mode: str
    window: int
    overlap: int
    starts: list[int]
    junctions: list[int] = field(default_factory=list)
    blends: list[tuple[int, int]] = field(default_factory=list)
    rounds: int = 0


def _pad_window(mel: np.ndarray, start: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    from violin_lightning.data.features import SILENCE_LOG_MEL

    seg = mel[start : start + W]
    n = seg.shape[0]
    out = np.full((W, mel.shape[1]), SILENCE_LOG_MEL, np.float32)
    out[:n] = seg
    valid = np.zeros(W, bool)
    valid[:n] = True
    return out, valid


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", disable=not enabled, dynamic_ncols=True)


def generate_autoregressive(
    sampler, mel: np.ndarray, performer: int, window: int, generator=None, progress: bool = True
) -> LongForm:
    """Windows of ``window`` frames one after another, each conditioned on the last ``n_prev`` frames of
    the previous one (the first with ``prev_mask`` False). ``mel [F, n_mels]`` log-mel (not normalised)."""
    F, W, npv = mel.shape[0], int(window), sampler.n_prev
    starts = list(range(0, F, W))
    out = np.zeros((len(starts) * W, sk.N_ROWS, 3), np.float32)
    bar = _progress(len(starts) * _evals(sampler), f"autoregressive, {len(starts)} windows", progress)
    sampler.on_step = bar.update if progress else None
    perf = torch.tensor([performer])
    try:
        for k, s in enumerate(starts):
            mw, valid = _pad_window(mel, s, W)
            if k == 0 or npv == 0:
                prev, pmask = None, None
            else:
                lo = max(s - npv, 0)
                pv = out[lo:s]
                if pv.shape[0] < npv:  # a window shorter than n_prev: repeat its first frame
                    pv = np.concatenate([np.repeat(pv[:1], npv - pv.shape[0], 0), pv])
                prev = torch.from_numpy(pv)[None]
                pmask = torch.ones(1, npv, dtype=torch.bool)
            x0, _ = sampler(
                torch.from_numpy(mw)[None], perf, prev=prev, prev_mask=pmask,
                mask=torch.from_numpy(valid)[None], generator=generator,
            )  # fmt: skip
            out[s : s + W] = x0[0].float().cpu().numpy()
    finally:
        sampler.on_step = None
        bar.close()
    return LongForm(out[:F], "autoregressive", W, 0, starts, junctions=starts[1:], rounds=len(starts))


def inpaint_starts(n_frames: int, window: int, overlap: int) -> list[int]:
    """Window starts ``0, H, 2H, ...`` (``H = window − overlap``) until a window reaches ``n_frames``."""
    H = window - overlap
    if n_frames <= window:
        return [0]
    k = math.ceil((n_frames - window) / H)
    return [i * H for i in range(k + 1)]


def generate_inpaint(
    sampler,
    mel: np.ndarray,
    performer: int,
    window: int,
    overlap: int,
    batch_windows: int = 16,
    generator=None,
    progress: bool = True,
) -> LongForm:
    """Overlapping windows (``overlap`` frames, ``1 <= overlap <= window // 2``) sampled jointly in rounds of
    up to ``batch_windows`` (see the module docstring), cross-faded with :func:`raised_cosine`."""
    F, W, ov = mel.shape[0], int(window), int(overlap)
    if not 1 <= ov <= W // 2:
        raise ValueError(f"overlap must be 1..{W // 2} frames for windows of {W} frames, got {ov}")
    npv = sampler.n_prev
    starts = inpaint_starts(F, W, ov)
    K = len(starts)
    total = starts[-1] + W
    out = np.zeros((total, sk.N_ROWS, 3), np.float32)
    rounds = [list(range(i, min(i + max(1, int(batch_windows)), K))) for i in range(0, K, max(1, int(batch_windows)))]
    bar = _progress(len(rounds) * _evals(sampler), f"inpaint, {K} windows in {len(rounds)} rounds", progress)
    sampler.on_step = bar.update if progress else None
    w = raised_cosine(ov)[:, None, None].astype(np.float32)
    try:
        for r, ks in enumerate(rounds):
            B = len(ks)
            mels, valids = zip(*[_pad_window(mel, starts[k], W) for k in ks], strict=True)
            mel_t = torch.from_numpy(np.stack(mels))
            valid_t = torch.from_numpy(np.stack(valids))
            prev = pmask = constraint = None
            if r > 0:
                s0 = starts[ks[0]]
                pv = out[max(s0 - npv, 0) : s0]
                prev = torch.zeros(B, npv, sk.N_ROWS, 3)
                prev[0] = torch.from_numpy(pv)
                pmask = torch.zeros(B, npv, dtype=torch.bool)
                pmask[0] = True
                cmask = torch.zeros(B, W, 1, 1, dtype=torch.bool)
                cmask[0, :ov] = True
                cval = torch.zeros(B, W, sk.N_ROWS, 3)
                cval[0, :ov] = torch.from_numpy(out[s0 : s0 + ov])
                constraint = (cmask, cval)
            x0, free = sampler(
                mel_t, torch.full((B,), int(performer)), prev=prev, prev_mask=pmask, mask=valid_t,
                constraint=constraint, chain=ov, generator=generator,
            )  # fmt: skip
            x0 = x0.float().cpu().numpy()
            free = free.float().cpu().numpy()
            for b, k in enumerate(ks):
                s = starts[k]
                if k == 0:
                    out[s : s + W] = x0[b]
                else:
                    out[s : s + ov] = (1.0 - w) * out[s : s + ov] + w * free[b, :ov]
                    out[s + ov : s + W] = x0[b, ov:]
    finally:
        sampler.on_step = None
        bar.close()
    junctions = sorted({j for s in starts[1:] for j in (s, s + ov) if j < F})
    blends = [(s, min(s + ov, F)) for s in starts[1:] if s < F]
    return LongForm(out[:F], "inpaint", W, ov, starts, junctions=junctions, blends=blends, rounds=len(rounds))


def _evals(sampler) -> int:
    return int(getattr(sampler, "evaluations", 1))


# ----------------------------------------------------------------------------------- measures


def per_frame_jerk(x: np.ndarray) -> np.ndarray:
    """``[F − 3]``: ``mean_d |Δ³x_i|`` (metres/frame³) over the flattened coordinates, ``Δ³x_i = x_{i+3} −
    3x_{i+2} + 3x_{i+1} − x_i`` (paper eq. 11 before the mean over frames)."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    d3 = x[3:] - 3 * x[2:-1] + 3 * x[1:-2] - x[:-3]
    return np.abs(d3).mean(-1)


def seam_jerk(x: np.ndarray, junctions: Sequence[int], blends: Sequence[tuple[int, int]] = (), rows=None) -> dict:
    """Jerk at window seams against jerk inside windows (raw motion ``x [F, R, 3]``).

    A third difference ``Δ³x_i`` (frames ``i..i+3``) *crosses* a junction ``j`` (a frame where the source of
    the output changes) when ``i < j <= i + 3``. ``seam`` = mean per-frame jerk of the differences that
    cross a junction; ``blend`` = mean over differences touching a cross-fade span; ``inside`` = mean
    over differences that neither cross a junction nor touch a blend. ``ratio = seam / inside``,
    ``blend_ratio = blend / inside`` (NaN when undefined). ``rows``: model-tensor rows (default all)."""
    x = np.asarray(x, dtype=np.float64)
    if rows is not None:
        x = x[:, list(rows)]
    j = per_frame_jerk(x)
    n = len(j)
    i = np.arange(n)
    cross = np.zeros(n, bool)
    for q in junctions:
        cross |= (i < q) & (q <= i + 3)
    touch = np.zeros(n, bool)
    for a, b in blends:
        touch |= (i + 3 >= a) & (i < b)
    inside = ~cross & ~touch
    mean = lambda m: float(j[m].mean()) if m.any() else float("nan")  # noqa: E731
    seam, blend, ins = mean(cross), mean(touch), mean(inside)
    return {
        "seam": seam,
        "inside": ins,
        "ratio": seam / ins if ins > 0 else float("nan"),
        "blend": blend,
        "blend_ratio": blend / ins if ins > 0 else float("nan"),
        "n_seam": int(cross.sum()),
        "n_inside": int(inside.sum()),
    }


def smooth_seams(x: np.ndarray, junctions: Sequence[int], radius: int = 4, sigma: float = 1.5) -> np.ndarray:
    """Optional post-filter: near each junction (± ``radius`` frames) the motion is blended (raised cosine
    in the distance to the junction) toward a Gaussian-smoothed copy (``sigma`` frames). Elsewhere the
    motion is unchanged. Reported separately from the raw seams."""
    from scipy.ndimage import gaussian_filter1d

    x = np.asarray(x, dtype=np.float64)
    sm = gaussian_filter1d(x, sigma, axis=0, mode="nearest")
    wgt = np.zeros(len(x))
    for q in junctions:
        d = np.abs(np.arange(len(x)) - (q - 0.5))
        wgt = np.maximum(wgt, np.where(d <= radius, 0.5 + 0.5 * np.cos(np.pi * d / (radius + 1)), 0.0))
    return ((1 - wgt)[:, None, None] * x + wgt[:, None, None] * sm).astype(np.float32)


# ----------------------------------------------------------------------------------- media


def preview_limits(joints, bow, violin, camera: str, heading: float, n: int = 60):
    """A fixed view ``(cx, cy, half_w, half_h)`` holding ``n`` evenly spread frames of the motion."""
    from violin_lightning import render

    idx = np.unique(np.linspace(0, len(joints) - 1, min(n, len(joints))).round().astype(int))
    pts = np.concatenate([render.scene_points(joints[i], bow[i], violin[i]) for i in idx])
    return render.view_limits(render.project(pts, camera, heading)[0])


def write_preview_video(
    path: Path,
    joints: np.ndarray,
    bow: np.ndarray,
    violin: np.ndarray,
    fps: float,
    audio_path: Path | None,
    camera: str = "side",
    size: tuple[int, int] = (384, 384),
    max_fps: float = 30.0,
    progress: bool = True,
    frame_png: Path | None = None,
) -> dict:
    """Render every frame (or every ``round(fps / max_fps)``-th) with :class:`render.FrameRenderer` from a
    fixed camera and pipe them to ``ffmpeg`` (H.264, yuv420p), with ``audio_path`` muxed in (AAC).
    ``frame_png``: also save the middle frame there. Returns ``{"frames", "video_fps", "seconds"}``."""
    from tqdm.auto import tqdm

    from violin_lightning import render

    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RuntimeError("ffmpeg is not on PATH")
    step = max(1, int(round(fps / max_fps)))
    vfps = fps / step
    heading = 0.0  # pelvis-anchored motion faces +y in every frame
    lim = preview_limits(joints, bow, violin, camera, heading)
    rend = render.FrameRenderer(camera, size, heading=heading, limits=lim)
    frames = range(0, len(joints), step)
    cmd = [ffmpeg, "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{size[0]}x{size[1]}", "-r", f"{vfps:.6f}", "-i", "-"]  # fmt: skip
    if audio_path is not None:
        cmd += ["-i", str(audio_path), "-map", "0:v", "-map", "1:a", "-c:a", "aac", "-b:a", "160k", "-shortest"]
    cmd += ["-c:v", _video_codec(ffmpeg), "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(path)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    mid = len(frames) // 2
    try:
        for n, i in enumerate(tqdm(frames, desc="preview video", unit="frame", disable=not progress)):
            img = rend(joints[i], bow[i], violin[i])
            if n == mid and frame_png is not None:
                _save_png(frame_png, img)
            proc.stdin.write(np.ascontiguousarray(img).tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        rc = proc.wait()
    except BrokenPipeError:
        rc = proc.wait()
        err = proc.stderr.read().decode(errors="replace")
    finally:
        rend.close()
    if rc != 0:
        raise RuntimeError(f"ffmpeg failed (exit {rc}): {err.strip()[-500:]}")
    return {"frames": len(frames), "video_fps": vfps, "seconds": time.perf_counter() - t0}


def _video_codec(ffmpeg: str) -> str:
    try:
        enc = subprocess.run([ffmpeg, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return "mpeg4"
    return "libx264" if "libx264" in enc else "mpeg4"


def _save_png(path: Path, img: np.ndarray) -> None:
    from matplotlib.image import imsave

    imsave(str(path), img)


def write_contact_sheet(path: Path, x_local: np.ndarray, fps: float, camera: str = "side", n: int = 8) -> Path:
    """``preview.png``: ``n`` evenly spread frames of the motion in one row (pelvis-anchored)."""
    from violin_lightning import render

    idx = np.unique(np.linspace(0, len(x_local) - 1, min(n, len(x_local))).round().astype(int))
    return render.render_motion_strip(x_local, None, idx, path, cameras=(camera,), fps=fps, heading=0.0)


def find_audio_generator(spec: ModelSpec, ckpt: Path, a_ckpt: os.PathLike | str | None):
    """``(A or None, message)``: A from ``a_ckpt`` when given, else from the path stored in M's checkpoint
    (relative paths are tried from the working directory and from the checkpoint's folders), whose
    sha256 must match the one M recorded."""
    from violin_lightning.models.audio_generator import AudioGeneratorModule
    from violin_lightning.models.motion_diffusion import file_sha256

    if a_ckpt is not None:
        path = Path(a_ckpt)
        if not path.is_file():
            raise GenerateError(f"A checkpoint {path} (a_ckpt) does not exist")
        note = ""
        if spec.a_sha256 and file_sha256(path) != spec.a_sha256:
            note = " (not the A this M was trained with: its sha256 differs)"
        a = AudioGeneratorModule.load_frozen(path)
        if abs(float(a.fps) - spec.fps) > 1e-6:
            raise GenerateError(f"A checkpoint {path} (a_ckpt) reads motion at {a.fps:g} fps but M makes {spec.fps:g} fps")
        return a, f"A from {path}{note}"
    if not spec.a_checkpoint:
        return None, f"no A checkpoint is recorded in {ckpt} and none was given (a_ckpt=...)"
    stored = Path(spec.a_checkpoint)
    cands = [stored] if stored.is_absolute() else [stored, *(p / stored for p in Path(ckpt).resolve().parents)]
    path = next((c for c in cands if c.is_file()), None)
    if path is None:
        return None, f"the A checkpoint recorded in {ckpt} ({stored}) does not exist; pass a_ckpt=..."
    if spec.a_sha256 and file_sha256(path) != spec.a_sha256:
        return None, (
            f"the A checkpoint at {path} is not the one recorded in {ckpt} (sha256 differs); pass a_ckpt=... "
            "to use it anyway"
        )
    a = AudioGeneratorModule.load_frozen(path)
    if abs(float(a.fps) - spec.fps) > 1e-6:
        return None, f"the A checkpoint {path} reads motion at {a.fps:g} fps but M makes {spec.fps:g} fps"
    return a, f"A from {path} (recorded in M's checkpoint)"


@torch.no_grad()
def midi_from_motion_long(a, x: np.ndarray, window: int, device: torch.device) -> np.ndarray:
    """A's rolls ``[F, 3, P]`` for long motion ``x [F, 77, 3]``, in windows of ``window`` frames (batched;
    the last padded and masked)."""
    F = len(x)
    K = math.ceil(F / window)
    xs = np.zeros((K * window, sk.N_ROWS, 3), np.float32)
    xs[:F] = x
    xs[F:] = x[-1]
    mask = np.zeros(K * window, bool)
    mask[:F] = True
    a = a.to(device)
    xt = torch.from_numpy(xs).view(K, window, sk.N_ROWS, 3).to(device)
    mt = torch.from_numpy(mask).view(K, window).to(device)
    rolls = a.midi_from_motion(xt, mask=mt)
    return rolls.reshape(K * window, *rolls.shape[2:])[:F].float().cpu().numpy()


# ----------------------------------------------------------------------------------- the command


def _say(msg: str) -> None:
    print(f"violin-generate: {msg}", file=sys.stderr, flush=True)


def _prepare_out(out_dir: Path, overwrite: bool) -> Path:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise GenerateError(f"output path {out_dir} exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise GenerateError(f"output folder {out_dir} exists and is not empty; choose another out=... or overwrite=true")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary folder
    return tmp


def _finish_out(tmp: Path, out_dir: Path) -> None:
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out_dir)


def generate(
    audio_path: os.PathLike | str,
    ckpt: os.PathLike | str,
    out_dir: os.PathLike | str,
    performer: int = 0,
    sampler: str = "ddim",
    steps: int = 50,
    eta: float = 0.0,
    mode: str = "autoregressive",
    overlap: float = 0.5,
    seed: int = 0,
    device: str = "auto",
    a_ckpt: os.PathLike | str | None = None,
    video: bool = True,
    progress: bool = True,
    *,
    window: int | None = None,
    batch_windows: int = 16,
    camera: str = "side",
    bvh: bool = True,
    postfilter: bool = False,
    overwrite: bool = False,
) -> dict:
    """Generate motion for ``audio_path`` with the M checkpoint ``ckpt`` into the folder ``out_dir``.

    ``performer``: index of the performer one-hot (0..n_performers−1). ``sampler``: "ddim" (``steps``,
    ``eta``) or "ddpm". ``mode``: "autoregressive" or "inpaint" (``overlap``: fraction of the window,
    0 < overlap <= 0.5). ``seed``: the sampling noise. ``device``: "auto", "cpu", "cuda", ... ``a_ckpt``:
    A for ``replay.wav`` (default: the A recorded in M's checkpoint). ``video``: write the preview.
    ``window``: override the window length (frames). ``batch_windows``: windows per round (inpaint).
    ``postfilter``: also store a seam-smoothed copy ``x_local_smoothed`` (:func:`smooth_seams`) in the npz
    (the raw motion stays ``x_local``).

    Returns a dict: ``out_dir``, ``files`` (name -> path), ``n_frames``, ``duration_s``, ``fps``, ``windows``,
    ``rounds``, ``seams`` (:func:`seam_jerk` of the raw motion, and ``seams_postfilter``), ``bvh_error_mm``
    (round trip through bvhio; None when bvhio is missing), ``timings`` (seconds per stage), ``rtf``
    (sampling seconds / audio seconds) and ``rtf_total`` (all stages), ``messages``.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    messages: list[str] = []

    def note(msg: str) -> None:
        messages.append(msg)
        _say(msg)

    if mode not in MODES:
        raise GenerateError(f"mode must be one of {MODES}, got {mode!r}")
    if sampler not in SAMPLERS:
        raise GenerateError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    if mode == "inpaint" and not 0 < float(overlap) <= 0.5:
        raise GenerateError(f"overlap must be in (0, 0.5] (a fraction of the window), got {overlap}")
    audio_path, ckpt, out_dir = Path(audio_path), Path(ckpt), Path(out_dir)

    # Validate everything cheap before any heavy work and before anything is written.
    t0 = time.perf_counter()
    audio, sr = load_audio(audio_path)
    dev = resolve_device(device)
    model, spec = load_model(ckpt, dev, window=window)
    if not 0 <= int(performer) < spec.n_performers:
        raise GenerateError(f"performer {performer} is outside 0..{spec.n_performers - 1} for M checkpoint {ckpt}")
    timings["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mel = audio_mel(audio, sr, spec, what=f"audio file {audio_path}")
    timings["features"] = time.perf_counter() - t0
    duration = audio.shape[0] / sr
    if float(np.abs(audio).max()) < SILENCE_PEAK:
        note(f"{audio_path} is silent (peak < {SILENCE_PEAK:g}); generating motion for silence")
    F = mel.shape[0]
    W = spec.window
    _say(
        f"{audio_path.name}: {duration:.2f} s at {sr} Hz -> {F} frames at {spec.fps:g} fps; M windows of {W} "
        f"frames (feature config from {spec.source}); {mode}, {sampler}"
        + (f"-{steps}" if sampler == "ddim" else "")
        + f", device {dev}"
    )
    tmp = _prepare_out(out_dir, overwrite)
    try:
        gen = torch.Generator(device="cpu").manual_seed(int(seed))
        smp = MotionSampler(model, steps=steps, sampler=sampler, eta=eta)
        t0 = time.perf_counter()
        if mode == "autoregressive":
            lf = generate_autoregressive(smp, mel, int(performer), W, generator=gen, progress=progress)
        else:
            ov = max(1, min(int(round(float(overlap) * W)), W // 2))
            lf = generate_inpaint(smp, mel, int(performer), W, ov, batch_windows, generator=gen, progress=progress)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        timings["sample"] = time.perf_counter() - t0
        x = lf.x
        if not np.isfinite(x).all():
            raise GenerateError(f"M checkpoint {ckpt} produced non-finite motion")
        seams = seam_jerk(x, lf.junctions, lf.blends)
        smoothed = smooth_seams(x, lf.junctions) if postfilter and lf.junctions else None
        seams_pf = seam_jerk(smoothed, lf.junctions, lf.blends) if smoothed is not None else None

        from violin_lightning import export, geometry

        t0 = time.perf_counter()
        files: dict[str, Path] = {}
        meta = dict(
            performer=int(performer), sampler=sampler, steps=int(steps), eta=float(eta), mode=mode,
            window=W, overlap_frames=lf.overlap, seed=int(seed), window_starts=np.asarray(lf.starts, np.int64),
            junctions=np.asarray(lf.junctions, np.int64), checkpoint=str(ckpt), audio=str(audio_path),
            audio_sample_rate=int(sr),
        )  # fmt: skip
        if smoothed is not None:
            meta["x_local_smoothed"] = smoothed
        files["motion.npz"] = export.write_motion_npz(tmp / "motion.npz", x, spec.fps, **meta)
        joints, bow, violin = geometry.anchor_to_world(x)
        bvh_err = None
        if bvh:
            files["motion.bvh"] = export.write_bvh(tmp / "motion.bvh", joints, spec.fps)
            try:
                bvh_err = export.bvh_roundtrip_error(files["motion.bvh"], joints)
            except ImportError:
                note("bvhio is not installed: the BVH round trip is not checked")
        timings["export"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        if video:
            if shutil.which("ffmpeg"):
                wav = tmp / ".audio.wav"
                import soundfile as sf

                sf.write(str(wav), audio, sr, subtype="FLOAT")
                info = write_preview_video(
                    tmp / "preview.mp4", joints, bow, violin, spec.fps, wav, camera, progress=progress,
                    frame_png=tmp / "preview_frame.png",
                )  # fmt: skip
                wav.unlink()
                files["preview.mp4"] = tmp / "preview.mp4"
                files["preview_frame.png"] = tmp / "preview_frame.png"
                timings["video_frames"] = info["frames"]
            else:
                note("ffmpeg is not on PATH: no preview.mp4; wrote preview.png, a contact sheet of frames instead")
                files["preview.png"] = write_contact_sheet(tmp / "preview.png", x, spec.fps, camera)
        timings["preview"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        a, how = find_audio_generator(spec, ckpt, a_ckpt)
        n_notes = None
        if a is None:
            note(f"replay.wav skipped: {how}")
        else:
            from violin_lightning.data.audio import render_violin
            from violin_lightning.data.score import Score
            from violin_lightning.metrics.notes import rolls_to_notes

            rolls = midi_from_motion_long(a, x, W, dev)
            hp = a.hparams
            notes = rolls_to_notes(
                rolls, spec.fps, a.pitch_min, onset_threshold=float(hp.get("onset_threshold", 0.5)),
                frame_threshold=float(hp.get("frame_threshold", 0.5)),
            )  # fmt: skip
            n_notes = int(len(notes))
            sc = Score.from_array(notes, name=audio_path.stem)
            y = render_violin(sc, REPLAY_SAMPLE_RATE, seed=int(seed), duration=F / spec.fps, fps=spec.fps)
            import soundfile as sf

            sf.write(str(tmp / "replay.wav"), y, REPLAY_SAMPLE_RATE, subtype="PCM_16")
            sc.to_pretty_midi().write(str(tmp / "replay.mid"))
            files["replay.wav"], files["replay.mid"] = tmp / "replay.wav", tmp / "replay.mid"
            _say(f"replay: {how}; {n_notes} notes")
        timings["replay"] = time.perf_counter() - t0

        _finish_out(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    timings["total"] = time.perf_counter() - t_start
    result = {
        "out_dir": out_dir,
        "files": {k: out_dir / v.name for k, v in files.items()},
        "n_frames": F,
        "duration_s": duration,
        "fps": spec.fps,
        "window": W,
        "mode": mode,
        "windows": len(lf.starts),
        "rounds": lf.rounds,
        "seams": seams,
        "seams_postfilter": seams_pf,
        "bvh_error_mm": bvh_err,
        "bvh_bone_variation_mm": export.bone_length_variation(joints),
        "replay_notes": n_notes,
        "timings": timings,
        "rtf": timings["sample"] / duration,
        "rtf_total": timings["total"] / duration,
        "messages": messages,
    }
    _say(
        f"wrote {out_dir} ({', '.join(sorted(result['files']))}); sampling {timings['sample']:.1f} s "
        f"(RTF {result['rtf']:.2f}), total {timings['total']:.1f} s; seam jerk ratio {seams['ratio']:.2f}"
        + (f"; BVH round trip {bvh_err['mean_mm']:.2f} mm mean" if bvh_err else "")
    )
    return result


# ----------------------------------------------------------------------------------- entry point


def _run(cfg) -> dict:
    return generate(
        cfg.audio, cfg.ckpt, cfg.out, performer=int(cfg.performer), sampler=cfg.sampler, steps=int(cfg.steps),
        eta=float(cfg.eta), mode=cfg.mode, overlap=float(cfg.overlap), seed=int(cfg.seed), device=str(cfg.device),
        a_ckpt=cfg.get("a_ckpt"), video=bool(cfg.video), window=cfg.get("window"),
        batch_windows=int(cfg.get("batch_windows", 16)), camera=str(cfg.get("camera", "side")),
        postfilter=bool(cfg.get("postfilter", False)), overwrite=bool(cfg.get("overwrite", False)),
    )  # fmt: skip


def main() -> None:
    """``violin-generate audio=... ckpt=...`` (Hydra; see ``conf/generate.yaml``)."""
    import hydra

    config_path = str(Path(__file__).resolve().parent.parent / "conf")

    @hydra.main(version_base="1.3", config_path=config_path, config_name="generate")
    def _hydra_main(cfg) -> None:
        try:
            _run(cfg)
        except GenerateError as err:
            _say(f"error: {err}")
            raise SystemExit(2) from None

    _hydra_main()


if __name__ == "__main__":
    main()
