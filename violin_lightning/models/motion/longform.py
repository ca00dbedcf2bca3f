"""Long-form generation on M's one sampler, :meth:`MotionDiffusionModule.sample`: any length of audio
cut into windows of M's training length ``W``.

* ``mode="autoregressive"`` (the paper's ``x_prev``): windows follow each other without overlap; each
  is conditioned on the last ``n_prev`` (4) frames the previous window generated; the first has
  ``prev_mask`` False. Sequential, one window per call.
* ``mode="inpaint"`` (EDGE/ELGAR style): windows overlap by ``O`` frames (``1 <= O <= W // 2``). All
  windows of a round are sampled jointly in one batch with ``chain=O``: at every denoising step the
  first ``O`` frames of window ``k`` are set to the current x0 estimate of the last ``O`` frames of
  window ``k−1``, and window ``k``'s clean prefix is window ``k−1``'s estimate of the ``n_prev``
  frames before it. The first window of a later round is constrained the same way to the finished
  previous round (``constraint=(mask, value)``). The output cross-fades over each overlap with a
  raised cosine from window ``k−1``'s frames to window ``k``'s own (unconstrained) prediction, so
  both ends of the blend join the adjacent frames continuously.
  With ``join="fuse"``, instead, both windows' estimates of each overlap are cross-faded into one at
  every denoising step (the round's first window with the finished output's frames), so each window
  continues into its neighbour's frames; the output is then each window's final estimate.
* A piece shorter than a window (or the end of a piece) is padded with silent mel frames that are
  masked out (``mask`` False) and trimmed afterwards.

A guide's rows (``targets``, :meth:`violin_lightning.data.guide.Guide.targets` over the whole piece) are
imposed in every window at every denoising step, together with the overlap constraint.

Window ``k``'s sampling noise comes from its own generator, seeded by ``(seed, k)``
(:func:`violin_lightning.seeding.window_generators`), so in inpaint mode the result does not depend
on how many windows share a round. :func:`rolls_from_motion_long` reads long motion back through A in
the same windows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from violin_lightning import skeleton as sk
from violin_lightning.seeding import window_generators

MODES = ("autoregressive", "inpaint")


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


@dataclass
class SamplerSettings:
    """How each window is sampled: ``sampler`` ("ddim" or "ddpm"), its ``steps`` (network evaluations
    per window: DDIM's steps, or the timesteps DDPM's chain is respaced to; M's T: the full chain),
    DDIM's ``eta``, the noise ``seed``, and whether to show a progress bar."""

    sampler: str = "ddim"
    steps: int = 50
    eta: float = 0.0
    seed: int = 0
    progress: bool = True


def raised_cosine(n: int) -> np.ndarray:
    """Cross-fade weights ``[n]`` of the incoming window: ``0.5 − 0.5 cos(π (i + 0.5) / n)``, rising from
    near 0 to near 1 (the outgoing window gets ``1 − w``)."""
    i = np.arange(n, dtype=np.float64)
    return 0.5 - 0.5 * np.cos(np.pi * (i + 0.5) / max(n, 1))


def inpaint_starts(n_frames: int, window: int, overlap: int) -> list[int]:
    """Window starts ``0, H, 2H, ...`` (``H = window − overlap``) until a window reaches ``n_frames``."""
    H = window - overlap
    if n_frames <= window:
        return [0]
    k = math.ceil((n_frames - window) / H)
    return [i * H for i in range(k + 1)]


def pad_window(mel: np.ndarray, start: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """``(mel [W, n_mels], valid [W])`` of the window at ``start``; frames past the end are the
    log-mel of silence and invalid."""
    from violin_lightning.data.features import SILENCE_LOG_MEL

    seg = mel[start : start + W]
    n = seg.shape[0]
    out = np.full((W, mel.shape[1]), SILENCE_LOG_MEL, np.float32)
    out[:n] = seg
    valid = np.zeros(W, bool)
    valid[:n] = True
    return out, valid


def _bar(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="step", disable=not enabled, dynamic_ncols=True)


def _sample(m, s: SamplerSettings, mel, performer, windows, bar, **kw) -> tuple[np.ndarray, np.ndarray]:
    x0, free = m.sample(
        torch.from_numpy(mel), torch.full((mel.shape[0],), int(performer)), steps=s.steps, sampler=s.sampler,
        eta=s.eta, generator=window_generators(s.seed, windows), on_step=bar.update if s.progress else None,
        return_free=True, **kw,
    )  # fmt: skip
    return x0.float().cpu().numpy(), free.float().cpu().numpy()


def _targets_window(targets, start: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """The guide's ``(mask [W, 77, 1], value [W, 77, 3])`` for the window at ``start`` (nothing past the end)."""
    mask, value = targets
    mw = np.zeros((W, sk.N_ROWS, 1), bool)
    vw = np.zeros((W, sk.N_ROWS, 3), np.float32)
    n = min(W, len(mask) - start)
    mw[:n, :, 0], vw[:n] = mask[start : start + n], value[start : start + n]
    return mw, vw


def _stream_windows(stream: np.ndarray | None, starts: list[int], W: int) -> torch.Tensor | None:
    """The conditioning stream's windows ``[B, W, D]`` (zeros past the end: no guide there)."""
    if stream is None:
        return None
    out = np.zeros((len(starts), W, stream.shape[1]), np.float32)
    for b, s in enumerate(starts):
        seg = stream[s : s + W]
        out[b, : len(seg)] = seg
    return torch.from_numpy(out)


def _check_targets(targets, F: int) -> None:
    if targets is not None and len(targets[0]) != F:
        from violin_lightning.errors import InputError

        raise InputError(f"the guide has {len(targets[0])} frames but the audio has {F}")


def cross_fade_seams(starts: list[int], shared: int, n_frames: int) -> tuple[list[int], list[tuple[int, int]]]:
    """``(junctions, blends)`` of windows at ``starts`` whose first ``shared`` frames cross-fade from the
    previous window's: the frames where the output's source changes, and the cross-faded spans (none
    when ``shared`` is 0: the windows abut)."""
    junctions = sorted({j for s in starts[1:] for j in (s, s + shared) if j < n_frames})
    blends = [(s, min(s + shared, n_frames)) for s in starts[1:] if s < n_frames] if shared else []
    return junctions, blends


def autoregressive_starts(n_frames: int, window: int, blend: int) -> list[int]:
    """Window starts ``0, H, 2H, ...`` (``H = window − blend``) until the windows cover ``n_frames``."""
    H = window - blend
    return list(range(0, max(n_frames - blend, 1), H))


def generate_autoregressive(m, mel: np.ndarray, performer: int, window: int, settings: SamplerSettings,
                            targets=None, stream: np.ndarray | None = None, blend: int = 0) -> LongForm:  # fmt: skip
    """Windows of ``window`` frames one after another, each conditioned on the last ``n_prev`` frames before
    its start (the first with ``prev_mask`` False). ``mel [F, n_mels]`` log-mel (not normalised).
    ``targets``: a guide's ``(mask [F, 77], value [F, 77, 3])`` imposed at every denoising step;
    ``stream``: its conditioning stream ``[F, 19]`` (an M trained with the guide as a condition).

    ``blend`` (``0 <= blend <= window // 2`` frames): each window after the first starts ``blend`` frames
    before the previous one ends, and the output cross-fades (:func:`raised_cosine`) from the previous
    window's frames to the new window's over those frames. The new window is still conditioned on the
    ``n_prev`` frames before its start, so where a window's first frames do not continue the previous
    window's velocity, the change is spread over the blend instead of landing on one frame. 0: windows
    abut (the paper's layout)."""
    F, W, npv, bl = mel.shape[0], int(window), int(m.hparams.n_prev), int(blend)
    _check_targets(targets, F)
    if not 0 <= bl <= W // 2:
        raise ValueError(f"blend must be 0..{W // 2} frames for windows of {W} frames, got {bl}")
    starts = autoregressive_starts(F, W, bl)
    out = np.zeros((starts[-1] + W, sk.N_ROWS, 3), np.float32)
    w = raised_cosine(bl)[:, None, None].astype(np.float32)
    evals = m.sampling_evaluations(settings.sampler, settings.steps)
    with _bar(len(starts) * evals, f"autoregressive, {len(starts)} windows", settings.progress) as bar:
        for k, s in enumerate(starts):
            mw, valid = pad_window(mel, s, W)
            prev = pmask = None
            if k > 0 and npv > 0:
                pv = out[max(s - npv, 0) : s]
                if pv.shape[0] < npv:  # a window shorter than n_prev: repeat its first frame
                    pv = np.concatenate([np.repeat(pv[:1], npv - pv.shape[0], 0), pv])
                prev, pmask = torch.from_numpy(pv)[None], torch.ones(1, npv, dtype=torch.bool)
            cons = None
            if targets is not None:
                cm, cv = _targets_window(targets, s, W)
                cons = (torch.from_numpy(cm)[None], torch.from_numpy(cv)[None])
            x0, _ = _sample(m, settings, mw[None], performer, [k], bar, prev=prev, prev_mask=pmask,
                            mask=torch.from_numpy(valid)[None], constraint=cons,
                            guide=_stream_windows(stream, [s], W))  # fmt: skip
            if k == 0:
                out[s : s + W] = x0[0]
            else:
                out[s : s + bl] = (1.0 - w) * out[s : s + bl] + w * x0[0, :bl]
                out[s + bl : s + W] = x0[0, bl:]
    junctions, blends = cross_fade_seams(starts, bl, F)
    return LongForm(out[:F], "autoregressive", W, bl, starts, junctions=junctions, blends=blends, rounds=len(starts))


def _inpaint_round(mel: np.ndarray, starts: list[int], W: int, ov: int, npv: int, stream, targets, join: str,
                   out: np.ndarray | None) -> tuple[tuple, dict]:  # fmt: skip
    """The padded mel windows of one inpainting round (windows at ``starts``) and the sampler's arguments: the valid
    frames, the chain of ``ov`` frames and its ``join``, the guide stream, the guide's ``targets`` as a constraint,
    and, after the first round (``out``: the finished output so far), the first window's prefix and overlap taken
    from the finished frames (fused with them, or imposed)."""
    B = len(starts)
    mels, valids = zip(*[pad_window(mel, s, W) for s in starts], strict=True)
    kw: dict = {"mask": torch.from_numpy(np.stack(valids)), "chain": ov, "guide": _stream_windows(stream, starts, W)}
    cmask = torch.zeros(B, W, sk.N_ROWS, 1, dtype=torch.bool)
    cval = torch.zeros(B, W, sk.N_ROWS, 3)
    if targets is not None:
        for b, s in enumerate(starts):
            cm, cv = _targets_window(targets, s, W)
            cmask[b], cval[b] = torch.from_numpy(cm), torch.from_numpy(cv)
    kw["chain_join"] = join
    if out is not None:  # the round's first window continues the finished output
        s0 = starts[0]
        prev = torch.zeros(B, npv, sk.N_ROWS, 3)
        prev[0] = torch.from_numpy(out[max(s0 - npv, 0) : s0])
        pmask = torch.zeros(B, npv, dtype=torch.bool)
        pmask[0] = True
        if join == "fuse":
            kw["chain_lead"] = torch.from_numpy(out[s0 : s0 + ov].copy())
        else:
            cmask[0, :ov] = True
            cval[0, :ov] = torch.from_numpy(out[s0 : s0 + ov])
        kw.update(prev=prev, prev_mask=pmask)
    if bool(cmask.any()):
        kw["constraint"] = (cmask, cval)
    return mels, kw


def generate_inpaint(
    m, mel: np.ndarray, performer: int, window: int, overlap: int, settings: SamplerSettings, batch_windows: int = 16,
    targets=None, stream: np.ndarray | None = None, join: str = "impose",
) -> LongForm:  # fmt: skip
    """Overlapping windows (``overlap`` frames, ``1 <= overlap <= window // 2``) sampled jointly in rounds of
    up to ``batch_windows`` (see the module docstring), cross-faded with :func:`raised_cosine`.
    ``targets``: a guide's ``(mask [F, 77], value [F, 77, 3])`` imposed at every denoising step.
    ``join``: "impose" (each window's overlap replaced by the previous window's estimate at every step,
    then cross-faded to the window's own prediction afterwards) or "fuse" (both windows' estimates of
    the overlap cross-faded into one at every step, the round's first window fused with the finished
    output; the output is then each window's final estimate)."""
    F, W, ov, npv = mel.shape[0], int(window), int(overlap), int(m.hparams.n_prev)
    _check_targets(targets, F)
    if not 1 <= ov <= W // 2:
        raise ValueError(f"overlap must be 1..{W // 2} frames for windows of {W} frames, got {ov}")
    if batch_windows < 1:
        raise ValueError(f"batch_windows must be >= 1, got {batch_windows}")
    starts = inpaint_starts(F, W, ov)
    K = len(starts)
    out = np.zeros((starts[-1] + W, sk.N_ROWS, 3), np.float32)
    rounds = [list(range(i, min(i + batch_windows, K))) for i in range(0, K, batch_windows)]
    w = raised_cosine(ov)[:, None, None].astype(np.float32)
    evals = m.sampling_evaluations(settings.sampler, settings.steps)
    with _bar(len(rounds) * evals, f"inpaint, {K} windows in {len(rounds)} rounds", settings.progress) as bar:
        for r, ks in enumerate(rounds):
            mels, kw = _inpaint_round(mel, [starts[k] for k in ks], W, ov, npv, stream, targets, join,
                                      out if r > 0 else None)
            x0, free = _sample(m, settings, np.stack(mels), performer, ks, bar, **kw)
            for b, k in enumerate(ks):
                s = starts[k]
                if k == 0 or join == "fuse":  # fused: the overlaps are already one cross-fade of both windows
                    out[s : s + W] = x0[b]
                else:  # the guide's rows are the guide's in both windows, so they stay on it through the blend
                    inc = free[b, :ov]
                    if targets is not None:
                        gm = _targets_window(targets, s, ov)
                        inc = np.where(gm[0], gm[1], inc)
                    out[s : s + ov] = (1.0 - w) * out[s : s + ov] + w * inc
                    out[s + ov : s + W] = x0[b, ov:]
    junctions, blends = cross_fade_seams(starts, ov, F)
    return LongForm(out[:F], "inpaint", W, ov, starts, junctions=junctions, blends=blends, rounds=len(rounds))


def generate_long(
    m, mel: np.ndarray, performer: int, window: int, settings: SamplerSettings, mode: str = "autoregressive",
    overlap: float = 0.5, batch_windows: int = 16, targets=None, stream: np.ndarray | None = None, blend: float = 0.0,
    join: str = "impose",
) -> LongForm:
    """Long-form motion for ``mel [F, n_mels]`` in ``mode`` ("autoregressive" or "inpaint"; ``overlap``
    is a fraction of the window in (0, 0.5]); ``targets``: a guide's rows, imposed while sampling;
    ``blend``: the autoregressive windows' cross-fade (:func:`generate_autoregressive`), a fraction of the
    window in [0, 0.5]; ``join``: how inpainting joins its overlaps (:func:`generate_inpaint`)."""
    if mode == "autoregressive":
        bl = min(int(round(float(blend) * window)), window // 2)
        return generate_autoregressive(m, mel, performer, window, settings, targets, stream, bl)
    if mode == "inpaint":
        ov = max(1, min(int(round(float(overlap) * window)), window // 2))
        return generate_inpaint(m, mel, performer, window, ov, settings, batch_windows, targets, stream, join)
    raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


@torch.no_grad()
def rolls_from_motion_long(a, x: np.ndarray, window: int) -> np.ndarray:
    """A's rolls ``[F, 3, P]`` for long motion ``x [F, 77, 3]``, in windows of ``window`` frames (batched;
    the last padded with its final frame and masked)."""
    F = len(x)
    K = math.ceil(F / window)
    xs = np.zeros((K * window, sk.N_ROWS, 3), np.float32)
    xs[:F] = x
    xs[F:] = x[-1]
    mask = np.zeros(K * window, bool)
    mask[:F] = True
    dev = next(a.parameters()).device
    xt = torch.from_numpy(xs).view(K, window, sk.N_ROWS, 3).to(dev)
    mt = torch.from_numpy(mask).view(K, window).to(dev)
    rolls = a.midi_from_motion(xt, mask=mt)
    return rolls.reshape(K * window, *rolls.shape[2:])[:F].float().cpu().numpy()


def notes_from_motion_long(a, x: np.ndarray, window: int) -> np.ndarray:
    """The notes ``[N, 4]`` A reads from long motion ``x [F, 77, 3]`` (:func:`rolls_from_motion_long`, A's
    thresholds)."""
    from violin_lightning.metrics.notes import rolls_to_notes

    hp = a.hparams
    return rolls_to_notes(rolls_from_motion_long(a, x, window), float(a.fps), int(a.pitch_min),
                          float(hp.onset_threshold), float(hp.frame_threshold))  # fmt: skip


@torch.no_grad()
def transcribe_long(t, mel: np.ndarray, window: int, progress: bool = False, batch_windows: int = 64) -> np.ndarray:
    """T's rolls ``[F, 3, P]`` for a whole piece's log-mel ``mel [F, n_mels]``: windows of ``window`` frames
    overlapping by half, read ``batch_windows`` at a time (a progress bar over the windows when
    ``progress``), each weighted by a raised cosine (a Hann window) so that every frame is read mostly
    from the windows it is central in."""
    F, W = len(mel), int(window)
    H = max(W // 2, 1)
    starts = list(range(0, max(F - H, 1), H))
    wins = [pad_window(mel, s, W) for s in starts]
    dev = t.head.weight.device
    parts = []
    with _bar(len(starts), "T", progress and len(starts) > batch_windows) as bar:
        for i in range(0, len(starts), int(batch_windows)):
            chunk = wins[i : i + int(batch_windows)]
            x = torch.from_numpy(np.stack([w[0] for w in chunk])).to(dev)
            valid = torch.from_numpy(np.stack([w[1] for w in chunk])).to(dev)
            parts.append(t.transcribe(x, valid).float().cpu().numpy())
            bar.update(len(chunk))
    probs = np.concatenate(parts)
    w = np.sin(np.pi * (np.arange(W) + 0.5) / W) ** 2 + 1e-3
    acc = np.zeros((starts[-1] + W, *probs.shape[2:]))
    tot = np.zeros(starts[-1] + W)
    for k, s in enumerate(starts):
        acc[s : s + W] += w[:, None, None] * probs[k]
        tot[s : s + W] += w
    return (acc[:F] / tot[:F, None, None]).astype(np.float32)
