"""generate: long-form windowing (stand-in sampler with an analytic answer), seams, and the command end
to end with a real tiny M checkpoint (trained 2 steps by a real Trainer), outputs and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch

from tests.tiny_models import FEATURES, FPS, N_MELS, N_PREV, WINDOW, write_audio
from violin_lightning import checkpoints, export, geometry, render
from violin_lightning import skeleton as sk
from violin_lightning.commands import generate as gen
from violin_lightning.data import features
from violin_lightning.metrics.seams import seam_jerk, smooth_seams
from violin_lightning.models.motion import longform

# ------------------------------------------------------------------------------ stand-in sampler


def g(f: np.ndarray | torch.Tensor):
    """The stand-in's smooth "motion" of absolute frame f."""
    return 0.1 * torch.sin(0.1 * f) if torch.is_tensor(f) else 0.1 * np.sin(0.1 * f)


class StandIn:
    """Stands in for M in :mod:`longform` (the same ``sample`` call). Mel channel 0 carries the absolute
    frame index; window b's free prediction is ``g(f) + c_b`` with ``c_b = 0.001 · (first frame of b)``."""

    class hparams:  # noqa: N801 - mimics a LightningModule's hparams
        n_prev = N_PREV

    def __init__(self) -> None:
        self.calls: list[dict] = []

    def sampling_evaluations(self, sampler, steps) -> int:
        return 1

    def sample(self, mel, performer, prev=None, prev_mask=None, steps=50, sampler="ddim", eta=0.0, generator=None,
               constraint=None, mask=None, progress=False, *, chain=0, on_step=None, return_free=False, guide=None,
               chain_join="impose", chain_lead=None):  # fmt: skip
        self.calls.append({"mel": mel.clone(), "prev": None if prev is None else prev.clone(), "generator": generator,
                           "prev_mask": prev_mask, "mask": mask.clone(), "constraint": constraint, "chain": chain,
                           "join": chain_join, "lead": chain_lead})  # fmt: skip
        f = mel[..., 0].double()
        c = 0.001 * f[:, :1]
        free = (g(f) + c)[..., None, None].expand(*f.shape, sk.N_ROWS, 3).float().clone()
        x0 = free.clone()
        if constraint is not None:
            x0 = torch.where(constraint[0], constraint[1], x0)
        if chain and chain_join == "fuse":  # both windows' frames cross-faded into one, by hand
            W, w = mel.shape[1], torch.from_numpy(longform.raised_cosine(chain)).float().view(-1, 1, 1)
            fused = (1 - w) * x0[:-1, W - chain :] + w * x0[1:, :chain]
            x0[1:, :chain], x0[:-1, W - chain :] = fused, fused
            if chain_lead is not None:
                x0[0, :chain] = (1 - w) * chain_lead + w * x0[0, :chain]
        elif chain:
            W = mel.shape[1]
            x0[1:, :chain] = x0[:-1, W - chain :]
        if on_step:
            on_step()
        return (x0, free) if return_free else x0


SETTINGS = longform.SamplerSettings(progress=False)


def frame_mel(n: int) -> np.ndarray:
    mel = np.zeros((n, N_MELS), np.float32)
    mel[:, 0] = np.arange(n)
    return mel


@pytest.mark.parametrize("n_frames", [10, 24, 75])
def test_autoregressive_windows_prev_and_padding(n_frames):
    s = StandIn()
    lf = longform.generate_autoregressive(s, frame_mel(n_frames), 0, WINDOW, SETTINGS)
    starts = list(range(0, n_frames, WINDOW))
    assert lf.starts == starts and lf.x.shape == (n_frames, sk.N_ROWS, 3) and lf.junctions == starts[1:]
    f = np.arange(n_frames)
    ref = g(f.astype(np.float64)) + 0.001 * (f // WINDOW * WINDOW)
    np.testing.assert_allclose(lf.x[:, 5, 1], ref, atol=1e-6)
    assert s.calls[0]["prev"] is None
    for k, st in enumerate(starts[1:], 1):
        np.testing.assert_allclose(s.calls[k]["prev"][0].numpy(), lf.x[st - N_PREV : st], atol=1e-7)
        assert s.calls[k]["prev_mask"].all()
    last = s.calls[-1]["mask"][0].numpy()
    assert last.sum() == n_frames - starts[-1] and not last[n_frames - starts[-1] :].any()
    # padded mel frames are silence
    assert (s.calls[-1]["mel"][0, last.sum() :, 1] == features.SILENCE_LOG_MEL).all()


def cross_faded_reference(n: int, starts: list[int], shared: int) -> np.ndarray:
    """The stand-in's output by hand: frame f holds window k's free prediction ``g(f) + c_k``, where k is
    the window whose pure part, or cross-fade head, holds f; in the first ``shared`` frames of a later
    window it is the raised-cosine blend from window k−1's ``c`` to window k's."""
    H = WINDOW - shared
    w = longform.raised_cosine(shared)
    ref = np.zeros(n)
    for f in range(n):
        k = min(f // H, len(starts) - 1)
        i, c_k = f - starts[k], 0.001 * starts[k]
        if k > 0 and i < shared:
            c_prev = 0.001 * starts[k - 1]
            ref[f] = g(np.float64(f)) + c_prev + w[i] * (c_k - c_prev)
        else:
            ref[f] = g(np.float64(f)) + c_k
    return ref


@pytest.mark.parametrize("join", ["impose", "fuse"])
@pytest.mark.parametrize("batch_windows", [1, 2, 16])
def test_inpaint_cross_fade_matches_analytic_reference(batch_windows, join):
    """Imposed and cross-faded afterwards, or fused at every step: the output is the same cross-fade of
    the windows' own predictions (the stand-in's are exact, so both joins agree)."""
    n, ov = 75, 12
    s = StandIn()
    lf = longform.generate_inpaint(s, frame_mel(n), 0, WINDOW, ov, SETTINGS, batch_windows=batch_windows, join=join)
    starts = longform.inpaint_starts(n, WINDOW, ov)
    assert lf.starts == starts and starts[-1] + WINDOW >= n and starts[-1] < n
    assert lf.rounds == -(-len(starts) // batch_windows)
    ref = cross_faded_reference(n, starts, ov)
    np.testing.assert_allclose(lf.x[:, 0, 0], ref, atol=1e-6)
    assert lf.blends == [(st, min(st + ov, n)) for st in starts[1:]]
    # A later round's first window is constrained (or fused) to, and prefixed by, the finished output.
    for call in s.calls[1:]:
        s0 = int(call["mel"][0, 0, 0])
        k = starts.index(s0)
        tail = g(np.arange(s0, s0 + ov, dtype=np.float64)) + 0.001 * starts[k - 1]  # window k-1's own frames
        assert call["join"] == join
        if join == "impose":
            cm, cv = call["constraint"]
            assert cm[0, :ov].all() and not cm[0, ov:].any() and not cm[1:].any() and call["lead"] is None
            np.testing.assert_allclose(cv[0, :ov, 0, 0].numpy(), tail, atol=1e-6)
        else:
            assert call["constraint"] is None
            np.testing.assert_allclose(call["lead"][:, 0, 0].numpy(), tail, atol=1e-6)
        np.testing.assert_allclose(call["prev"][0, :, 0, 0].numpy(), ref[s0 - N_PREV : s0], atol=1e-6)


@pytest.mark.parametrize("n_frames,blend", [(75, 6), (75, 12), (40, 4), (20, 6)])
def test_autoregressive_blend_matches_analytic_reference(n_frames, blend):
    """Each window after the first starts ``blend`` frames before the previous one ends, is prefixed by the
    ``n_prev`` output frames before its start, and the output cross-fades over the shared frames."""
    s = StandIn()
    lf = longform.generate_autoregressive(s, frame_mel(n_frames), 0, WINDOW, SETTINGS, blend=blend)
    H = WINDOW - blend
    starts = list(range(0, max(n_frames - blend, 1), H))
    assert lf.starts == starts and lf.overlap == blend and lf.x.shape == (n_frames, sk.N_ROWS, 3)
    assert starts[-1] + WINDOW >= n_frames
    ref = cross_faded_reference(n_frames, starts, blend)
    np.testing.assert_allclose(lf.x[:, 3, 2], ref, atol=1e-6)
    for k, st in enumerate(starts[1:], 1):
        assert int(s.calls[k]["mel"][0, 0, 0]) == st
        np.testing.assert_allclose(s.calls[k]["prev"][0, :, 3, 2].numpy(), ref[st - N_PREV : st], atol=1e-6)
    assert lf.blends == [(st, min(st + blend, n_frames)) for st in starts[1:]]
    assert lf.junctions == sorted({j for st in starts[1:] for j in (st, st + blend) if j < n_frames})


def test_autoregressive_blend_zero_is_the_abutting_layout():
    a = longform.generate_autoregressive(StandIn(), frame_mel(75), 0, WINDOW, SETTINGS)
    b = longform.generate_autoregressive(StandIn(), frame_mel(75), 0, WINDOW, SETTINGS, blend=0)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.starts == b.starts == [0, 24, 48, 72] and b.blends == [] and b.junctions == [24, 48, 72]
    with pytest.raises(ValueError, match="blend must be 0..12"):
        longform.generate_autoregressive(StandIn(), frame_mel(75), 0, WINDOW, SETTINGS, blend=13)


@pytest.mark.parametrize("mode", ["autoregressive", "inpaint"])
def test_guide_rows_stay_on_the_guide_through_the_cross_fade(mode):
    """The stand-in's free prediction ignores the guide; the guide's rows must still be the guide's in
    every output frame, blends included (the incoming window's rows are the guide's there too)."""
    n = 75
    mask = np.zeros((n, sk.N_ROWS), bool)
    mask[:, 10:14] = True
    value = np.zeros((n, sk.N_ROWS, 3), np.float32)
    value[:, 10:14] = 0.5 + 0.01 * np.arange(n, dtype=np.float32)[:, None, None]
    kw = {"blend": 8 / WINDOW} if mode == "autoregressive" else {"overlap": 8 / WINDOW}
    lf = longform.generate_long(StandIn(), frame_mel(n), 0, WINDOW, SETTINGS, mode=mode, targets=(mask, value), **kw)
    assert lf.overlap == 8 and lf.blends
    np.testing.assert_allclose(lf.x[:, 10:14], value[:, 10:14], atol=1e-6)
    f = np.arange(n)
    k = np.minimum(f // (WINDOW - 8), len(lf.starts) - 1)
    inside = np.ones(n, bool)
    for a, b in lf.blends:
        inside[a:b] = False
    np.testing.assert_allclose(lf.x[inside, 5, 0],
                               g(f[inside].astype(np.float64)) + 0.001 * np.asarray(lf.starts)[k[inside]], atol=1e-6)


def test_raised_cosine_is_a_partition_of_unity():
    w = longform.raised_cosine(16)
    np.testing.assert_allclose(w + w[::-1], 1.0, atol=1e-12)
    assert 0 < w[0] < 0.01 and 0.99 < w[-1] < 1 and np.all(np.diff(w) > 0)


def test_seam_jerk_against_hand_computed_values():
    t = np.arange(40, dtype=np.float64)
    a, h, j = 1e-4, 0.01, 20
    cubic = a * t**3
    x = np.zeros((40, 1, 1))
    x[:, 0, 0] = cubic
    r = seam_jerk(x, [j])
    assert r["ratio"] == pytest.approx(1.0) and r["inside"] == pytest.approx(6 * a)
    x[j:, 0, 0] += h  # a step at the junction: Δ³ gets +h, -2h, +h on the three differences crossing it
    r = seam_jerk(x, [j])
    seam = (abs(6 * a + h) + abs(6 * a - 2 * h) + abs(6 * a + h)) / 3
    assert r["n_seam"] == 3 and r["seam"] == pytest.approx(seam) and r["ratio"] == pytest.approx(seam / (6 * a))
    sm = smooth_seams(x, [j])
    assert seam_jerk(sm, [j])["seam"] < 0.5 * r["seam"]
    np.testing.assert_allclose(sm[:10], x[:10], atol=1e-7)  # unchanged away from the seam


# ------------------------------------------------------------------------------ a real tiny M


def test_model_spec_and_mel_follow_the_training_config(m_ckpt, tmp_path):
    spec = checkpoints.data_spec(checkpoints.load_m(m_ckpt))
    assert (spec.window, spec.fps, spec.n_prev, spec.n_mels) == (WINDOW, FPS, N_PREV, N_MELS)
    assert spec.features == FEATURES and str(m_ckpt) in spec.source
    y = np.random.default_rng(0).normal(0, 0.1, 44100).astype(np.float32)
    mel = spec.mel(y, 44100, "noise")
    ref = features.mel_spectrogram(y, 44100, FPS, n_mels=N_MELS, target_sr=24000, n_fft=512, fmin=50.0)
    np.testing.assert_array_equal(mel, ref)
    assert not np.allclose(mel, features.mel_spectrogram(y, 44100, FPS, n_mels=N_MELS))


def test_chained_sampler_ties_windows_and_constraint_holds(m_ckpt):
    model = checkpoints.load_m(m_ckpt)
    B, ov = 3, 8
    mel = torch.randn(B, WINDOW, N_MELS) - 6
    cm = torch.zeros(B, WINDOW, 1, 1, dtype=torch.bool)
    cm[0, :ov] = True
    cv = torch.full((B, WINDOW, sk.N_ROWS, 3), 0.123)
    x0, free = model.sample(mel, torch.zeros(B, dtype=torch.long), steps=5,
                            mask=torch.ones(B, WINDOW, dtype=torch.bool),
                            constraint=(cm, cv), chain=ov, generator=torch.Generator().manual_seed(0),
                            return_free=True)  # fmt: skip
    torch.testing.assert_close(x0[1:, :ov], x0[:-1, WINDOW - ov :], rtol=0, atol=1e-6)
    torch.testing.assert_close(x0[0, :ov], cv[0, :ov], rtol=0, atol=1e-6)
    torch.testing.assert_close(x0[:, ov:], free[:, ov:], rtol=0, atol=1e-6)  # free where nothing is imposed
    assert (free[:, :ov] - x0[:, :ov]).abs().max() > 1e-4


def test_fused_chain_cross_fades_both_windows_estimates_of_each_overlap(m_ckpt):
    """``chain_join="fuse"``: after the last step the windows agree on each overlap, which is the
    raised-cosine blend of the two windows' own last predictions; ``chain_lead`` is fused into window 0."""
    model = checkpoints.load_m(m_ckpt)
    B, ov = 3, 8
    mel = torch.randn(B, WINDOW, N_MELS) - 6
    lead = torch.full((ov, sk.N_ROWS, 3), 0.05)
    x0, free = model.sample(mel, torch.zeros(B, dtype=torch.long), steps=5,
                            mask=torch.ones(B, WINDOW, dtype=torch.bool),
                            chain=ov, chain_join="fuse", chain_lead=lead, generator=torch.Generator().manual_seed(0),
                            return_free=True)  # fmt: skip
    w = torch.from_numpy(longform.raised_cosine(ov)).float().view(-1, 1, 1)
    torch.testing.assert_close(x0[1:, :ov], x0[:-1, WINDOW - ov :], rtol=0, atol=1e-6)
    torch.testing.assert_close(x0[1:, :ov], (1 - w) * free[:-1, WINDOW - ov :] + w * free[1:, :ov], rtol=0, atol=1e-5)
    torch.testing.assert_close(x0[0, :ov], (1 - w) * lead + w * free[0, :ov], rtol=0, atol=1e-5)
    torch.testing.assert_close(x0[:, ov : WINDOW - ov], free[:, ov : WINDOW - ov], rtol=0, atol=1e-6)
    imposed = model.sample(mel, torch.zeros(B, dtype=torch.long), steps=5, mask=torch.ones(B, WINDOW, dtype=torch.bool),
                           chain=ov, generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert (imposed - x0).abs().max() > 1e-4  # the join changes the sample
    with pytest.raises(ValueError, match="chain_join must be one of"):
        model.sample(mel, torch.zeros(B, dtype=torch.long), steps=2, chain=ov, chain_join="average")


def test_per_window_generators_make_a_window_independent_of_its_batch(m_ckpt):
    """Window k's noise is its own stream: sampled alone or with others, in any position, it is the
    same sample."""
    from violin_lightning.seeding import window_generators

    model = checkpoints.load_m(m_ckpt)
    mel = torch.randn(3, WINDOW, N_MELS) - 6
    perf = torch.tensor([0, 1, 0])
    for sampler, eta in (("ddim", 0.0), ("ddim", 1.0), ("ddpm", 0.0)):
        kw = dict(steps=4, sampler=sampler, eta=eta)
        batch = model.sample(mel, perf, generator=window_generators(7, [0, 1, 2]), **kw)
        alone = model.sample(mel[1:2], perf[1:2], generator=window_generators(7, [1]), **kw)
        torch.testing.assert_close(batch[1:2], alone, rtol=0, atol=1e-5)
        other = model.sample(mel[1:2], perf[1:2], generator=window_generators(8, [1]), **kw)
        assert (other - alone).abs().max() > 1e-3  # the seed matters


@pytest.mark.parametrize("mode", ["autoregressive", "inpaint"])
def test_generate_end_to_end_with_odd_path(m_ckpt, a_ckpt, tmp_path, mode, monkeypatch):
    monkeypatch.setattr(render, "ffmpeg_exe", lambda: None)  # the no-ffmpeg path: a contact sheet
    audio = write_audio(tmp_path / "my täke ♪.wav", 2.5)
    out = tmp_path / "out dir é" / mode
    r = gen.generate(audio, m_ckpt, out, performer=1, steps=4, mode=mode, overlap=0.5, a_ckpt=a_ckpt, progress=False)
    F = 75
    assert r["n_frames"] == F and r["window"] == WINDOW
    assert sorted(p.name for p in out.iterdir()) == ["motion.bvh", "motion.npz", "preview.png", "replay.mid",
                                                     "replay.wav"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]
    d = np.load(out / "motion.npz")
    assert d["x_local"].shape == (F, sk.N_ROWS, 3) and d["joints"].shape == (F, sk.J, 3)
    j, b, v = geometry.anchor_to_world(d["x_local"].astype(np.float64))
    np.testing.assert_allclose(d["joints"], j, atol=1e-5)
    np.testing.assert_allclose(d["bow"], b, atol=1e-5)
    assert str(d["mode"]) == mode and int(d["performer"]) == 1 and float(d["fps"]) == FPS
    assert np.isfinite(r["bvh_error_mm"]["mean_mm"])
    y, sr = sf.read(out / "replay.wav")
    assert sr == export.REPLAY_SAMPLE_RATE and len(y) == round(F / FPS * sr)
    assert any("ffmpeg" in m for m in r["messages"])
    assert r["windows"] == (4 if mode == "autoregressive" else 6) and r["rtf"] > 0



#: generate() on the module's M (DDIM-4, seed 0, performer 1) for write_audio's 2.5 s: the motion's sum
#: and absolute sum, its first and last values, the window starts, the junctions and the seam jerk ratio.
GENERATED = {
    "autoregressive": (27.064573191638715, 2728.893491901524, 0.015049454756081104, -0.14378893375396729,
                       [0, 24, 48, 72], [24, 48, 72], 1.178197590929639),
    "inpaint": (32.41981288688561, 2731.3047596699225, 0.015049455687403679, -0.13458141684532166,
                [0, 12, 24, 36, 48, 60], [12, 24, 36, 48, 60, 72], 2.278361516282768),
}  # fmt: skip


@pytest.mark.parametrize("mode", sorted(GENERATED))
def test_generated_motion_is_the_recorded_one(m_ckpt, a_ckpt, tmp_path, mode):
    """The whole path from audio to motion.npz (mel, long-form sampling, the skeleton fit) gives the
    motion recorded for this input, window layout and seam measure included."""
    audio = write_audio(tmp_path / "in.wav", 2.5)
    r = gen.generate(audio, m_ckpt, tmp_path / mode, performer=1, steps=4, mode=mode, overlap=0.5, a_ckpt=a_ckpt,
                     progress=False, video=False, inpaint_join="impose")  # fmt: skip
    d = np.load(tmp_path / mode / "motion.npz")
    x = d["x_local"].astype(np.float64)
    total, absolute, first, last, starts, junctions, ratio = GENERATED[mode]
    np.testing.assert_allclose([x.sum(), np.abs(x).sum(), x[0, 0, 0], x[-1, -1, -1]], [total, absolute, first, last],
                               rtol=1e-5)  # fmt: skip
    assert d["window_starts"].tolist() == starts and d["junctions"].tolist() == junctions
    assert r["seams"]["ratio"] == pytest.approx(ratio, rel=1e-5)

def test_preview_mp4_has_its_frames_duration_and_audio(m_ckpt, tmp_path):
    """preview.mp4 through the ffmpeg of imageio-ffmpeg: read back, it holds one video frame per motion frame
    (45 at 30 fps for 1.5 s of audio), lasts the audio's 1.5 s, and carries an AAC audio stream."""
    import re
    import subprocess

    import imageio_ffmpeg

    assert render.ffmpeg_exe() is not None
    audio = write_audio(tmp_path / "in.wav", 1.5, stereo=False)
    r = gen.generate(audio, m_ckpt, tmp_path / "o", steps=2, progress=False, guide="none")
    mp4 = r["files"]["preview.mp4"]
    assert r["n_frames"] == 45 and not any("ffmpeg" in m for m in r["messages"])
    n_frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert n_frames == 45
    assert seconds == pytest.approx(1.5, abs=0.05)
    info = subprocess.run([render.ffmpeg_exe(), "-hide_banner", "-i", str(mp4)], capture_output=True, text=True).stderr
    video = re.search(r"Stream #0:\d.*: Video: (\w+).* (\d+)x(\d+).*?([\d.]+) fps", info)
    assert video and video.group(2, 3) == ("384", "384") and float(video.group(4)) == pytest.approx(30.0)
    assert re.search(r"Stream #0:\d.*: Audio: aac", info), info
    assert (tmp_path / "o" / "preview_frame.png").is_file() and not (tmp_path / "o" / ".audio.wav").exists()


def test_no_a_is_reported_and_replay_skipped(m_ckpt, tmp_path, monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name: None)
    audio = write_audio(tmp_path / "s.wav", 0.5, amp=0.0)  # silence works
    r = gen.generate(audio, m_ckpt, tmp_path / "o", steps=2, video=False, progress=False)
    assert any("silent" in m for m in r["messages"]) and any("replay.wav skipped" in m for m in r["messages"])
    assert not (tmp_path / "o" / "replay.wav").exists() and (tmp_path / "o" / "motion.npz").exists()


def _no_partial(parent: Path, out: Path) -> None:
    assert not out.exists()
    assert not [p for p in parent.iterdir() if p.name.startswith(f".{out.name}.")]


def test_bad_inputs_give_clear_errors_and_no_folder(m_ckpt, a_ckpt, tmp_path):
    out = tmp_path / "o"
    with pytest.raises(gen.GenerateError, match="does not exist"):
        gen.generate(tmp_path / "missing.wav", m_ckpt, out, progress=False)
    bad = tmp_path / "not audio.wav"
    bad.write_text("hello")
    with pytest.raises(gen.GenerateError, match="could not be read"):
        gen.generate(bad, m_ckpt, out, progress=False)
    short = write_audio(tmp_path / "short.wav", 2.5 / FPS)  # 2-3 frames
    with pytest.raises(gen.GenerateError, match="at least 4 frames"):
        gen.generate(short, m_ckpt, out, progress=False)
    ok = write_audio(tmp_path / "ok.wav", 0.5)
    with pytest.raises(gen.GenerateError, match=r"a\.ckpt is an A .*not an M "):
        gen.generate(ok, a_ckpt, out, progress=False)
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(gen.GenerateError, match="junk.ckpt"):
        gen.generate(ok, junk, out, progress=False)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1)}, "hyper_parameters": {"lr": 1.0}}, other)
    with pytest.raises(gen.GenerateError, match=r"other\.ckpt is not an M"):
        gen.generate(ok, other, out, progress=False)
    with pytest.raises(gen.GenerateError, match="performer 5"):
        gen.generate(ok, m_ckpt, out, performer=5, progress=False)
    _no_partial(tmp_path, out)


def test_failure_midway_leaves_no_folder(m_ckpt, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(export, "write_bvh", boom)
    out = tmp_path / "o"
    with pytest.raises(RuntimeError, match="disk full"):
        gen.generate(write_audio(tmp_path / "a.wav", 0.5), m_ckpt, out, steps=2, video=False, progress=False)
    _no_partial(tmp_path, out)


def test_a_full_disk_is_one_clear_error_and_leaves_no_folder(m_ckpt, tmp_path, monkeypatch):
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export, "write_bvh", full)
    out = tmp_path / "o"
    with pytest.raises(gen.GenerateError, match=r"writing .*o failed \(No space left on device\); nothing was kept"):
        gen.generate(write_audio(tmp_path / "a.wav", 0.5), m_ckpt, out, steps=2, video=False, progress=False)
    _no_partial(tmp_path, out)


def test_existing_output_folder_is_refused(m_ckpt, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(gen.GenerateError, match="not empty"):
        gen.generate(write_audio(tmp_path / "a.wav", 0.5), m_ckpt, out, steps=2, video=False, progress=False)
    assert (out / "keep.txt").exists()
