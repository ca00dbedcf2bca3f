"""Guided generation: the constraint holds the guide's rows exactly, the snap lands every fingertip,
generation reads the audio and never the true MIDI, and a transcription without notes or a guide of
the wrong length are handled."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.tiny_models import FPS, N_MELS, WINDOW, fixed_transcriber, write_audio
from violin_lightning import checkpoints, geometry
from violin_lightning import skeleton as sk
from violin_lightning.data.guide import guide_from_notes, stream
from violin_lightning.errors import InputError
from violin_lightning.models.guidance import Guidance, guide_for_audio, snap_to_guide
from violin_lightning.models.motion import longform, losses
from violin_lightning.seeding import window_generators

NOTES = np.array([[0.1, 0.4, 69, 80], [0.4, 0.7, 71, 90]])


def _batch(n: int = 3, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"mel": torch.randn(n, WINDOW, N_MELS, generator=g) - 6, "performer": torch.zeros(n, dtype=torch.long),
            "mask": torch.ones(n, WINDOW, dtype=torch.bool), "motion": torch.zeros(n, WINDOW, sk.N_ROWS, 3),
            "midi": torch.rand(n, WINDOW, 3, 48, generator=g).round()}  # fmt: skip


def test_the_constraint_holds_the_guides_rows_exactly(m_ckpt):
    m = checkpoints.load_m(m_ckpt)
    g = guide_from_notes(NOTES, WINDOW, FPS)
    guidance = Guidance(source="midi", fps=FPS)
    mask, value = guidance.constraint([g, None], torch.zeros(2, WINDOW, sk.N_ROWS, 3))
    x = m.sample(torch.randn(2, WINDOW, N_MELS) - 6, torch.zeros(2, dtype=torch.long), steps=5,
                 constraint=(mask, value),
                 generator=window_generators(0, [0, 1]))  # fmt: skip
    rows = list(sk.FINGERTIPS_LEFT) + list(sk.BOW_POSE_ROWS)
    torch.testing.assert_close(x[0, :, rows].double(), torch.from_numpy(g.targets("contact")[1][:, rows]), atol=2e-5,
                               rtol=0)
    assert not mask[1].any()  # a window without a guide is free
    free = m.sample(torch.randn(2, WINDOW, N_MELS) - 6, torch.zeros(2, dtype=torch.long), steps=5,
                    generator=window_generators(0, [0, 1]))
    assert (free[0, :, rows] - x[0, :, rows]).abs().max() > 1e-3


def test_the_snap_lands_every_fingertip_and_carries_the_right_hand_with_the_bow():
    rng = np.random.default_rng(0)
    g = guide_from_notes(NOTES, WINDOW, FPS)
    x = g.targets("hands")[1] + 0.01 * rng.normal(size=(WINDOW, sk.N_ROWS, 3))  # near the plan, not on it
    rot = geometry.rotation_z(0.05 * rng.normal(size=WINDOW)) @ g.bow_pose[:, :3]
    x[:, list(sk.BOW_POSE_ROWS)] = geometry.make_pose(rot, g.bow_pose[:, 3] + 0.01)
    y = snap_to_guide(x, g)
    np.testing.assert_allclose(y[:, list(sk.FINGERTIPS_LEFT)], g.fingertips, atol=1e-12)
    np.testing.assert_allclose(y[:, list(sk.BOW_POSE_ROWS)], g.bow_pose, atol=1e-12)
    r = list(sk.RIGHT_HAND_ROWS)
    np.testing.assert_allclose(geometry.points_to_local(y[:, r], y[:, list(sk.BOW_POSE_ROWS)]),
                               geometry.points_to_local(x[:, r], x[:, list(sk.BOW_POSE_ROWS)]), atol=1e-9)  # fmt: skip
    body = [i for i in range(sk.J) if i not in sk.HAND_ROWS and i not in sk.idx("l_wrist", "r_wrist")]
    np.testing.assert_array_equal(y[:, body], x[:, body])  # the snap touches the hands and the bow only
    palm = sk.idx("l_palm_centre", "l_hand_back")
    d_before = np.linalg.norm(x[:, palm[0]] - x[:, palm[1]], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(y[:, palm[0]] - y[:, palm[1]], axis=-1), d_before,
                               atol=1e-12)  # the palm is rigid


def test_generation_reads_the_audio_never_the_true_midi(m_ckpt):
    """With T as the source, shuffling the windows' MIDI leaves the notes, the constraint and the
    generated motion bit-identical; with the true MIDI as the source it does not."""
    m = checkpoints.load_m(m_ckpt)
    guidance = Guidance(source="t", transcriber=fixed_transcriber(), fps=FPS)
    batch = _batch()
    shuffled = dict(batch, midi=batch["midi"][torch.tensor([2, 0, 1])].flip(1))
    outs = []
    for b in (batch, shuffled):
        guides, notes = guidance.batch_guides(b)
        cons = guidance.constraint(guides, b["motion"])
        outs.append((notes, cons, m.sample(b["mel"], b["performer"], steps=4, mask=b["mask"], constraint=cons,
                                           generator=window_generators(0, [0, 1, 2]))))  # fmt: skip
    (n1, c1, x1), (n2, c2, x2) = outs
    assert all(np.array_equal(a, b) and len(a) for a, b in zip(n1, n2))
    assert torch.equal(c1[0], c2[0]) and torch.equal(c1[1], c2[1]) and torch.equal(x1, x2)
    truth = Guidance(source="midi", fps=FPS)
    assert not all(np.array_equal(a, b) for a, b in zip(truth.window_notes(batch), truth.window_notes(shuffled)))


def test_a_transcription_without_notes_gives_unguided_motion_and_says_so(m_ckpt, tmp_path):
    mel = np.random.default_rng(0).normal(-6, 1, (90, N_MELS)).astype(np.float32)
    guide, notes, msg = guide_for_audio("t", np.zeros(100), 8000, mel, FPS, WINDOW, fixed_transcriber(None))
    assert guide is None and len(notes) == 0 and "holds no playable note: generating unguided motion" in msg
    guide, notes, msg = guide_for_audio("t", np.zeros(100), 8000, mel, FPS, WINDOW, fixed_transcriber(69))
    assert guide is not None and guide.n_frames == 90 and len(notes) >= 1 and "guided by the transcription of T" in msg


def test_generate_with_a_transcriber_writes_the_transcription(m_ckpt, tmp_path, monkeypatch):
    import pretty_midi

    from violin_lightning.commands import generate

    monkeypatch.setattr("shutil.which", lambda name: None)
    t_path = tmp_path / "t.ckpt"
    t = fixed_transcriber(69)
    torch.save({"state_dict": t.state_dict(), "hyper_parameters": dict(t.hparams), "transcriber": {"fps": FPS}}, t_path)
    audio = write_audio(tmp_path / "a.wav", 1.5)
    for guide_mode in ("constrain", "snap"):
        out = tmp_path / f"out-{guide_mode}"
        r = generate.generate(audio, m_ckpt, out, steps=3, video=False, progress=False, guide="t", t_ckpt=t_path,
                              guide_mode=guide_mode)  # fmt: skip
        midi = pretty_midi.PrettyMIDI(str(out / "transcription.mid"))
        assert [n.pitch for n in midi.instruments[0].notes] == [69]
        assert any("guided by the transcription of T" in msg for msg in r["messages"])
        x = np.load(out / "motion.npz")["x_local"]
        g = guide_from_notes(t.read_notes(longform.transcribe_long(t, np.zeros((len(x), N_MELS), np.float32), WINDOW)),
                             len(x), FPS)
        np.testing.assert_allclose(x[:, list(sk.FINGERTIPS_LEFT)], g.fingertips, atol=2e-4)  # the guide's fingertips


def test_a_guide_of_the_wrong_length_is_refused(m_ckpt):
    m = checkpoints.load_m(m_ckpt)
    g = guide_from_notes(NOTES, 50, FPS)
    with pytest.raises(InputError, match="the guide has 50 frames but the audio has 60"):
        longform.generate_long(m, np.zeros((60, N_MELS), np.float32), 0, WINDOW,
                               longform.SamplerSettings(progress=False),
                               targets=g.targets("contact"))  # fmt: skip


def test_contact_losses_against_hand_computed_distances():
    from violin_lightning.models.motion.losses import CONTACT_SCALE_M, PRESS_HEIGHT_M, contact_losses

    B, F = 1, 4
    x = torch.zeros(B, F, sk.N_ROWS, 3, dtype=torch.float64)
    x[:, :, list(sk.BOW_R_ROWS)] = torch.eye(3, dtype=torch.float64)  # hair along x, through the frog at 0
    tip = sk.FINGERTIPS_LEFT[1]  # the middle finger stops
    x[0, :, tip] = torch.tensor([0.10, 0.0, 0.02])
    guide = torch.zeros(B, F, 18, dtype=torch.float64)
    guide[..., 4] = 1.0  # a string sounds
    guide[..., 8] = 2 / 4  # finger 2
    guide[0, 3, 4] = 0.0  # ... except in the last frame
    points = torch.zeros(B, F, 2, 3, dtype=torch.float64)
    points[0, :, 0] = torch.tensor([0.10, 0.0, 0.01])  # the stop point: the tip is 1 cm above it, less the pad
    points[0, :, 1] = torch.tensor([0.30, 0.02, 0.0])  # 2 cm from the hair line
    out = contact_losses(x, guide, points, torch.ones(B, F, dtype=torch.bool))
    assert float(out["loss_contact"]) == pytest.approx(((0.01 - PRESS_HEIGHT_M) / CONTACT_SCALE_M) ** 2)
    assert float(out["loss_bow_contact"]) == pytest.approx((0.02 / CONTACT_SCALE_M) ** 2)


def test_an_m_trained_with_the_guide_as_input_uses_it(m_ckpt):
    """The guide stream starts at zero (the unguided M); after it is trained, a guide changes the
    sample, the classifier-free weight scales the change, and the training guide is dropped for a
    share of the windows."""
    from violin_lightning.models.motion.module import MotionDiffusionModule

    torch.manual_seed(0)
    m = MotionDiffusionModule(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, n_performers=2,
                              n_mels=N_MELS,
                              fps=FPS, timesteps=20, compute_ard=False, guide_conditioning=True,
                              guide_dropout=0.5)  # fmt: skip
    m.set_stats({"motion_mean": np.zeros((77, 3), np.float32), "motion_std": np.ones((77, 3), np.float32),
                 "mel_mean": np.zeros(N_MELS, np.float32), "mel_std": np.ones(N_MELS, np.float32)})  # fmt: skip
    mel, perf = torch.randn(2, WINDOW, N_MELS), torch.zeros(2, dtype=torch.long)
    g = torch.from_numpy(np.stack([stream(guide_from_notes(NOTES, WINDOW, FPS), WINDOW)] * 2))
    kw = dict(steps=3, generator=window_generators(0, [0, 1]))
    assert torch.equal(m.sample(mel, perf, guide=g, **kw), m.sample(mel, perf, **kw))  # zero-initialised stream
    with torch.no_grad():
        m.net.guide_in.weight.normal_(0, 0.5)
        m.net.out.weight.normal_(0, 0.1)
    plain, guided = m.sample(mel, perf, **kw), m.sample(mel, perf, guide=g, **kw)
    strong = m.sample(mel, perf, guide=g, guidance_weight=3.0, **kw)
    assert (guided - plain).abs().max() > 1e-4 and (strong - guided).abs().max() > 1e-4
    batch = {"guide": torch.ones(64, WINDOW, 18)}
    tg = losses.training_guide(m, batch, torch.Generator().manual_seed(0))
    kept = tg[:, 0, -1]
    assert tg.shape == (64, WINDOW, 19) and 0.3 < float(kept.mean()) < 0.7 and set(kept.tolist()) <= {0.0, 1.0}


def test_m_records_which_guide_it_was_trained_with():
    from violin_lightning.models.motion.module import GUIDE_REF_KEY, MotionDiffusionModule

    kw = dict(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, n_performers=2, n_mels=N_MELS, fps=FPS, timesteps=10)
    for extra, expect in (({}, "none"),
                          ({"guide_conditioning": True, "guide_jitter": 2},
                           "jittered by up to 2 frames, as a condition"),
                          ({"loss_weights": {"contact": 0.1}}, "in the contact losses")):  # fmt: skip
        ckpt: dict = {"state_dict": {}}
        m = MotionDiffusionModule(**kw, **extra)
        m.set_stats({"motion_mean": np.zeros((77, 3), np.float32), "motion_std": np.ones((77, 3), np.float32),
                     "mel_mean": np.zeros(N_MELS, np.float32), "mel_std": np.ones(N_MELS, np.float32)})  # fmt: skip
        m.on_save_checkpoint(ckpt)
        assert ckpt[GUIDE_REF_KEY] == m.training_guide_source() and expect in ckpt[GUIDE_REF_KEY]
