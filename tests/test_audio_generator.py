"""Tests of A, the audio generator (violin_lightning.models.audio_generator)."""

from __future__ import annotations

import warnings

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from violin_lightning import skeleton
from violin_lightning.models.audio_generator import (
    CHECKPOINT_KEY,
    AudioGeneratorModule,
    LayoutMismatchError,
    data_layout,
    pianoroll_image,
    sonify_notes,
)
from violin_lightning.models.components.ddp import first_differences

FPS = 30.0
PMIN, PMAX = 55, 102
P = PMAX - PMIN + 1
N_FRAMES = 32
ROWS = list(skeleton.A_INPUT_ROWS)

TINY = dict(d_model=32, n_heads=2, d_ff=64, n_enc=2, n_dec=1, dropout=0.0, fps=FPS, pitch_min=PMIN,
            pitch_max=PMAX, warmup_steps=0, lr=3e-3, feature_stats_batches=2)  # fmt: skip


def make_window(rng: np.random.Generator, n_frames: int = N_FRAMES, n_valid: int | None = None) -> dict:
    """A window whose rolls follow the motion: a bow-like row oscillates and every reversal starts a
    note whose pitch is set by the left index fingertip's x coordinate."""
    n_valid = n_frames if n_valid is None else n_valid
    t = np.arange(n_frames) / FPS
    motion = 0.3 + 0.02 * rng.standard_normal((n_frames, skeleton.N_ROWS, 3)).cumsum(0) / np.sqrt(n_frames)
    period = int(rng.integers(6, 10))
    phase = (np.arange(n_frames) // period) % 2
    motion[:, skeleton.BOW_T_ROW, 0] = 0.1 + 0.4 * np.where(phase == 0, (np.arange(n_frames) % period) / period,
                                                             1 - (np.arange(n_frames) % period) / period)  # fmt: skip
    midi = np.zeros((n_frames, 3, P), dtype=np.float32)
    tip = skeleton.JOINT_INDEX["l_index_tip"]
    for start in range(0, n_frames, period):
        end = min(start + period, n_frames)
        pitch = int(rng.integers(60, 90))
        motion[start:end, tip, 0] = 0.01 * (pitch - 60)
        vel = float(rng.integers(40, 120))
        midi[start, 0, pitch - PMIN] = 1.0
        midi[start:end, 1, pitch - PMIN] = 1.0
        midi[start:end, 2, pitch - PMIN] = vel / 127.0
    mask = np.zeros(n_frames, dtype=bool)
    mask[:n_valid] = True
    midi[~mask] = 0.0
    del t
    return {"motion": torch.from_numpy(motion.astype(np.float32)), "midi": torch.from_numpy(midi),
            "mask": torch.from_numpy(mask)}  # fmt: skip


class TinyDataModule(L.LightningDataModule):
    """Synthetic windows with the batch keys A uses, ``.stats`` from the training windows."""

    def __init__(self, n_train: int = 8, n_val: int = 4, batch_size: int = 4, seed: int = 0) -> None:
        super().__init__()
        rng = np.random.default_rng(seed)
        self.train_items = [make_window(rng) for _ in range(n_train)]
        self.val_items = [make_window(rng, n_valid=N_FRAMES - 5 * (i % 2)) for i in range(n_val)]
        self.batch_size = batch_size
        self.fps, self.pitch_min, self.pitch_max = FPS, PMIN, PMAX
        allm = np.concatenate([w["motion"].numpy() for w in self.train_items])
        self.stats = {
            "motion_mean": allm.mean(0).astype(np.float32),
            "motion_std": allm.std(0).astype(np.float32),
        }

    def train_dataloader(self):
        return DataLoader(self.train_items, batch_size=self.batch_size, shuffle=False)

    def val_dataloader(self):
        return DataLoader(self.val_items, batch_size=self.batch_size, shuffle=False)

    def test_dataloader(self):
        return self.val_dataloader()


def layout_with(**override) -> dict:
    lay = data_layout(FPS, PMIN, PMAX)
    assert lay == {**skeleton.layout(), "pitch_min": PMIN, "pitch_max": PMAX, "fps": FPS}
    lay.update(override)
    return lay


def _trainer(tmp_path, max_steps: int, logger=False) -> L.Trainer:
    return L.Trainer(
        max_steps=max_steps, accelerator="cpu", devices=1, logger=logger, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
        default_root_dir=str(tmp_path), limit_val_batches=1,
    )  # fmt: skip


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A tiny A fitted for 3 steps through a real Trainer (TensorBoard logger, media on), saved."""
    from lightning.pytorch.loggers import TensorBoardLogger

    tmp = tmp_path_factory.mktemp("a_fit")
    torch.manual_seed(0)
    dm = TinyDataModule()
    model = AudioGeneratorModule(**TINY, log_media=True, media_sample_rate=8000)
    logger = TensorBoardLogger(str(tmp), name="a")
    trainer = _trainer(tmp, 3, logger=logger)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer.fit(model, datamodule=dm)
    path = tmp / "a.ckpt"
    trainer.save_checkpoint(str(path))
    return {"dm": dm, "model": model, "trainer": trainer, "path": path, "logdir": logger.log_dir}


# ---------------------------------------------------------------------------------------- losses
def _np_bce(z: np.ndarray, y: np.ndarray, pw: float = 1.0) -> np.ndarray:
    log_p = -np.logaddexp(0.0, -z)  # log sigmoid(z)
    log_q = -np.logaddexp(0.0, z)  # log (1 - sigmoid(z))
    return -(pw * y * log_p + (1 - y) * log_q)


def test_losses_match_numpy_reference():
    torch.manual_seed(1)
    model = AudioGeneratorModule(
        **TINY, onset_pos_weight=7.0, onset_weight=0.5, frame_weight=2.0, midi_velocity_weight=3.0
    )
    rng = np.random.default_rng(2)
    logits = rng.standard_normal((2, 10, 3, P)) * 2
    midi = np.zeros((2, 10, 3, P))
    midi[:, :, 0] = rng.random((2, 10, P)) < 0.05
    midi[:, :, 1] = rng.random((2, 10, P)) < 0.2
    midi[:, :, 2] = midi[:, :, 1] * rng.random((2, 10, P))
    mask = np.ones((2, 10), dtype=bool)
    mask[1, 6:] = False
    out = model.compute_losses(torch.tensor(logits, dtype=torch.float32), torch.tensor(midi, dtype=torch.float32),
                               torch.tensor(mask))  # fmt: skip
    m = mask[..., None].repeat(P, -1)
    ref_on = _np_bce(logits[:, :, 0], midi[:, :, 0], 7.0)[m].mean()
    ref_fr = _np_bce(logits[:, :, 1], midi[:, :, 1])[m].mean()
    act = m & (midi[:, :, 1] > 0.5)
    ref_vel = ((1 / (1 + np.exp(-logits[:, :, 2])) - midi[:, :, 2]) ** 2)[act].mean()
    np.testing.assert_allclose(out["loss_onset"].item(), ref_on, rtol=1e-5)
    np.testing.assert_allclose(out["loss_frame"].item(), ref_fr, rtol=1e-5)
    np.testing.assert_allclose(out["loss_midi_velocity"].item(), ref_vel, rtol=1e-5)
    np.testing.assert_allclose(out["loss"].item(), 0.5 * ref_on + 2.0 * ref_fr + 3.0 * ref_vel, rtol=1e-5)


def test_first_differences_with_mask():
    x = torch.arange(12.0).view(1, 6, 2) ** 2
    mask = torch.tensor([[True, True, True, False, True, True]])
    d = first_differences(x, mask)
    ref = np.zeros((6, 2))
    xn = x[0].numpy()
    for t in (1, 2, 5):  # pairs with both frames valid
        ref[t] = xn[t] - xn[t - 1]
    np.testing.assert_allclose(d[0].numpy(), ref)


def test_overfit_one_batch_loss_falls():
    torch.manual_seed(0)
    dm = TinyDataModule(n_train=4, batch_size=4)
    model = AudioGeneratorModule(**TINY)
    model.set_input_stats(dm.stats["motion_mean"], dm.stats["motion_std"])
    model.estimate_feature_stats(dm.train_dataloader())
    batch = next(iter(dm.train_dataloader()))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
    losses = []
    for _ in range(60):
        _, out = model._step(batch)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(out["loss"].item())
    assert losses[-1] < 0.3 * losses[0], (losses[0], losses[-1])
    # The model now reproduces the frame roll of that batch.
    model.eval()
    with torch.no_grad():
        probs = model.midi_from_motion(batch["motion"], batch["mask"])
    pred = (probs[:, :, 1] > 0.5)[batch["mask"]]
    true = (batch["midi"][:, :, 1] > 0.5)[batch["mask"]]
    tp = (pred & true).sum().item()
    f1 = 2 * tp / (pred.sum().item() + true.sum().item())
    assert f1 > 0.8, f1


def test_probabilities_gate_velocity_by_frame():
    z = torch.randn(2, 5, 3, P) * 3
    sig = 1 / (1 + np.exp(-z.numpy().astype(np.float64)))
    gated = AudioGeneratorModule(**TINY).probabilities(z).numpy()
    plain = AudioGeneratorModule(**TINY, gate_velocity=False).probabilities(z).numpy()
    np.testing.assert_allclose(gated[:, :, :2], sig[:, :, :2], rtol=1e-5)
    np.testing.assert_allclose(gated[:, :, 2], sig[:, :, 2] * sig[:, :, 1], rtol=1e-5)
    np.testing.assert_allclose(plain, sig, rtol=1e-5)


# ---------------------------------------------------------------------------------------- gradients
def test_midi_from_motion_is_differentiable_wrt_motion():
    torch.manual_seed(0)
    dm = TinyDataModule(n_train=2, batch_size=2)
    model = AudioGeneratorModule(**TINY).double()
    model.set_input_stats(dm.stats["motion_mean"], dm.stats["motion_std"])
    model.estimate_feature_stats(dm.train_dataloader())
    model.eval()
    x = dm.train_items[0]["motion"][None, :4].double().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda v: model.midi_from_motion(v), (x,), eps=1e-6, atol=1e-5, fast_mode=True
    )
    y = model.midi_from_motion(x)
    assert y.shape == (1, 4, 3, P) and float(y.detach().min()) >= 0.0 and float(y.detach().max()) <= 1.0
    (g,) = torch.autograd.grad(y.square().sum(), x)
    others = sorted(set(range(skeleton.N_ROWS)) - set(ROWS))
    assert torch.all(g[:, :, others] == 0)  # rows A does not read get no gradient
    assert torch.all(g[:, :, ROWS].abs().sum(dim=(0, 1, 3)) > 0)  # every input row does


# ---------------------------------------------------------------------------------------- checkpoint
def test_fit_sets_normalizer_and_velocity_stats(fitted):
    dm, model = fitted["dm"], fitted["model"]
    np.testing.assert_allclose(model.normalizer.mean.numpy(), dm.stats["motion_mean"][ROWS], rtol=1e-6)
    np.testing.assert_allclose(model.normalizer.std.numpy(), dm.stats["motion_std"][ROWS], rtol=1e-6)
    # Velocity scale: RMS of the first differences of the normalised rows over the training windows.
    xs = np.stack([w["motion"].numpy() for w in dm.train_items])[:, :, ROWS]
    xn = (xs - dm.stats["motion_mean"][ROWS]) / dm.stats["motion_std"][ROWS]
    rms = np.sqrt((np.diff(xn, axis=1) ** 2).mean(axis=(0, 1)))
    np.testing.assert_allclose(model.velocity_normalizer.std.numpy(), np.maximum(rms, 1e-3), rtol=1e-4)
    np.testing.assert_array_equal(model.velocity_normalizer.mean.numpy(), 0.0)


def test_checkpoint_loads_weights_only_and_holds_stats(fitted):
    dm = fitted["dm"]
    ckpt = torch.load(fitted["path"], map_location="cpu", weights_only=True)
    sd = ckpt["state_dict"]
    np.testing.assert_allclose(sd["normalizer.mean"].numpy(), dm.stats["motion_mean"][ROWS], rtol=1e-6)
    np.testing.assert_allclose(sd["normalizer.std"].numpy(), dm.stats["motion_std"][ROWS], rtol=1e-6)
    assert bool(sd["normalizer.initialized"]) and bool(sd["velocity_normalizer.initialized"])
    desc = ckpt[CHECKPOINT_KEY]
    np.testing.assert_allclose(desc["normalizer"]["mean"].numpy(), dm.stats["motion_mean"][ROWS], rtol=1e-6)
    assert desc["input_rows"] == ROWS
    assert (desc["pitch_min"], desc["pitch_max"], desc["fps"]) == (PMIN, PMAX, FPS)
    assert desc["layout"]["joints"] == list(skeleton.JOINTS)
    assert ckpt["hyper_parameters"]["d_model"] == 32
    for v in ckpt["hyper_parameters"].values():
        assert v is None or type(v) in (int, float, bool, str, list), (type(v), v)


def test_round_trip_gives_identical_outputs(fitted):
    model = fitted["model"].eval()
    loaded = AudioGeneratorModule.load_frozen(fitted["path"])
    x = torch.stack([w["motion"] for w in fitted["dm"].val_items])
    mask = torch.stack([w["mask"] for w in fitted["dm"].val_items])
    with torch.no_grad():
        a = model.midi_from_motion(x, mask)
        b = loaded.midi_from_motion(x, mask)
    assert torch.equal(a, b)
    # Lightning's own loader restores the same module (hparams are the constructor's arguments).
    plain = AudioGeneratorModule.load_from_checkpoint(
        fitted["path"], map_location="cpu", weights_only=True
    ).eval()
    with torch.no_grad():
        assert torch.equal(plain.midi_from_motion(x, mask), a)
    assert loaded.layout() == model.layout()
    assert (loaded.pitch_min, loaded.pitch_max, loaded.fps, loaded.input_rows) == (
        PMIN,
        PMAX,
        FPS,
        tuple(ROWS),
    )


def test_load_frozen_eval_and_no_grad(fitted):
    loaded = AudioGeneratorModule.load_frozen(fitted["path"])
    params = list(loaded.parameters())
    assert len(params) > 0
    assert not any(p.requires_grad for p in params)
    assert not loaded.training and not any(m.training for m in loaded.modules())
    # Gradients still flow to the input through the frozen network (M's L_ARD).
    x = fitted["dm"].val_items[0]["motion"][None].clone().requires_grad_(True)
    loaded.midi_from_motion(x).sum().backward()
    assert x.grad is not None and float(x.grad.abs().sum()) > 0
    assert all(p.grad is None for p in params)


def test_layout_mismatch_is_refused_naming_the_file(fitted, tmp_path):
    path = fitted["path"]
    loaded = AudioGeneratorModule.load_frozen(path)
    loaded.check_compatible(layout_with())  # the data's own layout passes
    loaded.check_compatible(layout_with(a_input_rows=[0, 1, 2]))  # A picks its own rows from the tensor
    with pytest.raises(LayoutMismatchError, match=r"pitch_max is 102 in A but 96") as e:
        loaded.check_compatible(layout_with(pitch_max=96))
    assert str(path) in str(e.value)
    with pytest.raises(LayoutMismatchError, match=r"fps is 30.0 in A but 60") as e:
        loaded.check_compatible(layout_with(fps=60))
    assert str(path) in str(e.value)
    joints = list(skeleton.JOINTS)
    joints[30] = "l_extra_marker"
    with pytest.raises(LayoutMismatchError, match=r"joint set differs.*row 30") as e:
        loaded.check_compatible(layout_with(joints=joints))
    assert str(path) in str(e.value)
    with pytest.raises(LayoutMismatchError, match=r"n_rows is 77 in A but 76"):
        loaded.check_compatible(layout_with(n_rows=76, joints=joints[:-1]))
    with pytest.raises(LayoutMismatchError, match=r"gives no pitch_min, pitch_max, fps"):
        loaded.check_compatible(skeleton.layout())
    with pytest.raises(LayoutMismatchError, match=str(path)):
        AudioGeneratorModule.load_frozen(path, layout=layout_with(pitch_min=48))
    # A checkpoint trained on another skeleton is refused at load.
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    ckpt[CHECKPOINT_KEY]["layout"]["joints"] = joints
    other = tmp_path / "other_skeleton.ckpt"
    torch.save(ckpt, other)
    with pytest.raises(LayoutMismatchError, match=str(other)):
        AudioGeneratorModule.load_frozen(other)


def test_fit_refuses_datamodule_with_other_fps(tmp_path):
    dm = TinyDataModule(n_train=4)
    dm.fps = 60.0
    model = AudioGeneratorModule(**TINY)
    with pytest.raises(LayoutMismatchError, match="fps is 30.0 in the model config but 60.0"):
        _trainer(tmp_path, 1).fit(model, datamodule=dm)


# ---------------------------------------------------------------------------------------- metrics, media
def test_fit_logs_metrics_and_media(fitted):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    m = fitted["trainer"].callback_metrics
    for k in ("train/loss", "train/loss_onset", "train/loss_frame", "train/loss_midi_velocity", "val/loss",
              "val/frame_f1", "val/note_f1", "val/onset_f1", "val/ard_gt"):  # fmt: skip
        assert k in m and torch.isfinite(m[k]), k
    ea = EventAccumulator(fitted["logdir"], size_guidance={"images": 0, "audio": 0})
    ea.Reload()
    assert "val/pianoroll" in ea.Tags()["images"]
    assert {"val/audio_pred", "val/audio_true"} <= set(ea.Tags()["audio"])


class _OracleA(AudioGeneratorModule):
    """A whose logits are the true rolls (for checking the evaluation wiring)."""

    def _step(self, batch):
        midi = batch["midi"]
        v = midi[:, :, 2].clamp(1e-3, 1 - 1e-3)
        logits = torch.stack(
            [(2 * midi[:, :, 0] - 1) * 8, (2 * midi[:, :, 1] - 1) * 8, torch.log(v / (1 - v))], 2
        )
        return logits, self.compute_losses(logits, midi, batch.get("mask"))


def test_validation_metrics_of_perfect_prediction(tmp_path):
    dm = TinyDataModule(n_val=4)
    model = _OracleA(**TINY)
    trainer = L.Trainer(
        accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False
    )
    (res,) = trainer.validate(model, datamodule=dm, verbose=False)
    assert res["val/frame_f1"] == pytest.approx(1.0)
    assert res["val/note_f1"] == pytest.approx(1.0)
    assert res["val/onset_f1"] == pytest.approx(1.0)
    # ARD reference: mean over valid frames of the L2 distance of the 3P vector.
    midi = np.stack([w["midi"].numpy() for w in dm.val_items]).astype(np.float64)
    mask = np.stack([w["mask"].numpy() for w in dm.val_items])
    s = 1 / (1 + np.exp(-8.0))
    pred = midi.copy()
    pred[:, :, :2] = np.where(midi[:, :, :2] > 0.5, s, 1 - s)
    pred[:, :, 2] = np.clip(midi[:, :, 2], 1e-3, 1 - 1e-3) * pred[:, :, 1]  # velocity gated by p_frame
    dist = np.sqrt(((pred - midi) ** 2).sum(axis=(2, 3)))
    assert res["val/ard_gt"] == pytest.approx(dist[mask].mean(), rel=1e-4)


def test_sonify_notes_gives_the_pitch():
    sr = 8000
    audio = sonify_notes(np.array([[0.0, 0.5, 69, 100]]), sr, duration=1.0)
    assert audio.shape == (sr,) and audio.dtype == np.float32
    assert np.abs(audio).max() == pytest.approx(0.9, abs=1e-6)
    spec = np.abs(np.fft.rfft(audio[: sr // 2]))
    freq = np.fft.rfftfreq(sr // 2, 1 / sr)[spec.argmax()]
    assert abs(freq - 440.0) < 3.0
    assert np.abs(audio[int(0.65 * sr) :]).max() < 1e-6  # silent after the note and its 0.1 s fade
    assert np.all(sonify_notes(np.zeros((0, 4)), sr, 0.5) == 0)


def test_pianoroll_image_is_rgb():
    rolls = np.zeros((40, 3, P), dtype=np.float32)
    rolls[5:20, 1, 10] = 1
    rolls[5, 0, 10] = 1
    img = pianoroll_image(rolls, rolls * 0.7, FPS, PMIN)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] > 100 and img.shape[1] > 100 and img.std() > 0


# ---------------------------------------------------------------------------------------- string features
def test_string_features_stats_round_trip_and_row_check(tmp_path):
    """``string_features`` + ``attn_window``: the fingertip-to-string statistics are estimated at fit
    start (against a NumPy reference of the same geometry), travel in the checkpoint, and the
    frozen copy reproduces the outputs exactly."""
    from tests.test_string_features import _numpy_reference

    torch.manual_seed(0)
    dm = TinyDataModule()
    model = AudioGeneratorModule(**TINY, string_features=True, attn_window=4, log_media=False)
    trainer = _trainer(tmp_path, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer.fit(model, datamodule=dm)
    tips = np.concatenate([w["motion"].numpy()[:, list(skeleton.FINGERTIPS_LEFT)] for w in dm.train_items])
    ref = np.stack([_numpy_reference(t.astype(np.float64)) for t in tips])  # [N, 4, 4, 4]
    np.testing.assert_allclose(model.string_normalizer.mean.numpy(), ref.mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(model.string_normalizer.std.numpy(), np.maximum(ref.std(0), 1e-3), rtol=1e-3, atol=1e-5)
    path = tmp_path / "a_sf.ckpt"
    trainer.save_checkpoint(str(path))
    loaded = AudioGeneratorModule.load_frozen(path)
    assert loaded.hparams.string_features and loaded.hparams.attn_window == 4
    assert loaded.transformer.attn_window == 4
    x = torch.stack([w["motion"] for w in dm.val_items])
    mask = torch.stack([w["mask"] for w in dm.val_items])
    with torch.no_grad():
        assert torch.equal(model.eval().midi_from_motion(x, mask), loaded.midi_from_motion(x, mask))
    no_tips = [r for r in ROWS if r not in skeleton.FINGERTIPS_LEFT]
    with pytest.raises(ValueError, match="l_index_tip"):
        AudioGeneratorModule(**TINY, input_rows=no_tips, string_features=True)


def test_pitch_candidates_start_neutral_round_trip_and_reach_the_fingertips(tmp_path):
    """``pitch_candidates``: zero gates at initialisation (the logits equal the plain head's), the
    frozen copy reproduces the outputs, the onset and frame logits (not the velocity) depend on the
    gates, and the gradient of the output reaches the left fingertips through the kernels."""
    torch.manual_seed(0)
    dm = TinyDataModule()
    model = AudioGeneratorModule(**TINY, string_features=True, pitch_candidates=True, log_media=False)
    x = torch.stack([w["motion"] for w in dm.val_items])
    mask = torch.stack([w["mask"] for w in dm.val_items])
    model.set_input_stats(x.flatten(0, 1).mean(0), x.flatten(0, 1).std(0) + 1e-3)
    model.estimate_feature_stats([{"motion": x, "mask": mask}])
    xn = model.normalize_input(x)
    with torch.no_grad():
        coords = model.string_coordinates(xn)
        h = model.input_proj(torch.cat([xn.flatten(2),
                                        model.velocity_normalizer.normalize(first_differences(xn, mask)).flatten(2),
                                        model.string_normalizer.normalize(coords).flatten(2)], -1))
        plain = model.head(model.transformer(h, key_padding_mask=~mask)).view(*x.shape[:2], 3, P)
        torch.testing.assert_close(model(xn, mask), plain)
        torch.nn.init.normal_(model.candidate_gate.weight, std=0.5)
        moved = model(xn, mask) - plain
    assert moved[:, :, :2].abs().amax() > 0.1 and torch.all(moved[:, :, 2] == 0)
    trainer = _trainer(tmp_path, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer.fit(model, datamodule=dm)
    path = tmp_path / "a_pc.ckpt"
    trainer.save_checkpoint(str(path))
    loaded = AudioGeneratorModule.load_frozen(path)
    assert loaded.hparams.pitch_candidates and loaded.hparams.candidate_sigma == pytest.approx(0.35)
    with torch.no_grad():
        assert torch.equal(model.eval().midi_from_motion(x, mask), loaded.midi_from_motion(x, mask))
    # Constant gates and a constant plain head: the onset and frame outputs depend on the motion only
    # through the kernels, so the gradient reaches the left fingertips and no other row.
    bare = AudioGeneratorModule(**TINY, pitch_candidates=True, log_media=False, use_velocity_features=False)
    bare.set_input_stats(x.flatten(0, 1).mean(0), x.flatten(0, 1).std(0) + 1e-3)
    torch.nn.init.zeros_(bare.head.weight)
    torch.nn.init.normal_(bare.candidate_gate.bias, std=1.0)
    xg = x[:1].clone().requires_grad_(True)
    bare.midi_from_motion(xg, mask[:1])[..., :2, :].sum().backward()
    g = xg.grad.abs().sum(dim=(0, 1, 3))
    assert torch.all(g[list(skeleton.FINGERTIPS_LEFT)] > 0)
    others = [r for r in range(skeleton.N_ROWS) if r not in skeleton.FINGERTIPS_LEFT]
    assert torch.all(g[others] == 0)
    no_tips = [r for r in ROWS if r not in skeleton.FINGERTIPS_LEFT]
    with pytest.raises(ValueError, match="pitch_candidates needs the left fingertips"):
        AudioGeneratorModule(**TINY, input_rows=no_tips, pitch_candidates=True)
