"""MotionDiffusionModule: losses, the frozen A (gradients, optimizer, checkpoints, EMA), sampling."""

from __future__ import annotations

import math
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from lightning.pytorch.callbacks import EMAWeightAveraging
from torch.utils.data import DataLoader

from violin_lightning import skeleton
from violin_lightning.checkpoint_io import file_sha256
from violin_lightning.errors import LayoutMismatchError
from violin_lightning.models.audio_generator import CHECKPOINT_KEY, AudioGeneratorModule
from violin_lightning.models.motion import losses
from violin_lightning.models.motion.borrowed import A_REF_KEY
from violin_lightning.models.motion.module import MotionDiffusionModule

FPS, F, B, N_MELS, N_PREV, P = 30.0, 12, 2, 8, 4, 48


def toy_batches(n: int, seed: int = 0) -> list[dict]:
    """Windows of smooth motion around a random rest pose, with mel, rolls, a prefix and masks."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(0, 0.3, (skeleton.N_ROWS, 3))
    out = []
    for i in range(n):
        tt = np.arange(-N_PREV, F)[:, None, None] / FPS
        phase = rng.uniform(0, 2 * np.pi, (1, skeleton.N_ROWS, 3))
        x = rest + 0.05 * np.sin(2 * np.pi * 1.5 * tt + phase)
        mask = np.ones(F, dtype=bool)
        if i % 2:
            mask[-3:] = False  # padding at the end
        midi = np.zeros((F, 3, P), dtype=np.float32)
        midi[:, 1, 10 + i % 5] = 1.0
        midi[0, 0, 10 + i % 5] = 1.0
        midi[:, 2, 10 + i % 5] = 0.6
        out.append(
            {
                "motion": torch.tensor(x[N_PREV:], dtype=torch.float32),
                "prev": torch.tensor(x[:N_PREV], dtype=torch.float32),
                "prev_mask": torch.tensor([i % 3 != 0] * N_PREV),
                "mel": torch.tensor(rng.normal(-4, 1, (F, N_MELS)), dtype=torch.float32),
                "midi": torch.tensor(midi),
                "performer": torch.tensor(i % 2),
                "mask": torch.tensor(mask),
                "take": torch.tensor(i),
            }
        )
    return out


def collate(items: list[dict]) -> dict:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def stats_of(items: list[dict]) -> dict:
    m = torch.cat([it["motion"] for it in items]).numpy()
    mel = torch.cat([it["mel"] for it in items]).numpy()
    return {
        "motion_mean": m.mean(0),
        "motion_std": m.std(0) + 1e-3,
        "mel_mean": mel.mean(0),
        "mel_std": mel.std(0),
    }


class ToyDataModule(L.LightningDataModule):
    def __init__(self, n: int = 4, fps: float = FPS) -> None:
        super().__init__()
        self.items = toy_batches(n)
        self.stats = stats_of(self.items)
        self.fps, self.pitch_min, self.pitch_max = fps, 55, 102
        self.n_prev, self.n_mels, self.n_performers = N_PREV, N_MELS, 2

    def train_dataloader(self):
        return DataLoader(self.items, batch_size=B, shuffle=False, collate_fn=collate)

    def val_dataloader(self):
        return DataLoader(self.items[:B], batch_size=B, shuffle=False, collate_fn=collate)


@pytest.fixture(autouse=True)
def _one_thread():
    """One intra-op thread: on a loaded 2-core machine two contending threads run these tiny models
    ~10-20x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def a_ckpt(tmp_path_factory) -> Path:
    """A tiny real A (random weights), saved as a self-describing checkpoint."""
    torch.manual_seed(1)
    a = AudioGeneratorModule(
        d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, fps=FPS,
        use_velocity_features=False, log_media=False, warmup_steps=1,
    )  # fmt: skip
    st = stats_of(toy_batches(4))
    a.set_input_stats(st["motion_mean"], st["motion_std"])
    path = tmp_path_factory.mktemp("a") / "a.ckpt"
    torch.save({"state_dict": a.state_dict(), CHECKPOINT_KEY: a.describe()}, path)
    return path


def make_m(a_ckpt: Path | None = None, **kw) -> MotionDiffusionModule:
    args = dict(
        d_model=16, n_heads=2, d_ff=32, n_enc=2, n_dec=1, dropout=0.0, n_performers=2, n_prev=N_PREV,
        n_mels=N_MELS, fps=FPS, timesteps=50, warmup_steps=1, lr=1e-3, val_sampler_steps=3,
        a_checkpoint=None if a_ckpt is None else str(a_ckpt), oracle_measures=False,
    )  # fmt: skip
    args.update(kw)
    m = MotionDiffusionModule(**args)
    m.set_stats(stats_of(toy_batches(4)))
    return m


def trainer(**kw) -> L.Trainer:
    args = dict(
        accelerator="cpu", devices=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, max_steps=4, num_sanity_val_steps=0, limit_val_batches=1,
        check_val_every_n_epoch=None,
    )  # fmt: skip
    args.update(kw)
    return L.Trainer(**args)


def a_state(a_ckpt: Path) -> dict:
    return torch.load(a_ckpt, weights_only=True)["state_dict"]


# ---------------------------------------------------------------------------------- losses


def test_loss_pose_matches_masked_formula_and_optional_terms_off():
    torch.manual_seed(0)
    m = make_m(compute_ard=False)
    batch = collate(toy_batches(2))
    t = torch.tensor([3, 40])
    out = m.compute_losses(batch, t=t, noise=torch.randn(B, F, skeleton.N_ROWS, 3))
    # The output layer is zero-initialised, so x0_hat = 0: L_pose is the masked mean of x0_norm².
    st = stats_of(toy_batches(4))
    x0n = (batch["motion"].numpy() - st["motion_mean"]) / np.maximum(st["motion_std"], 1e-6)
    mk = batch["mask"].numpy()
    ref = (x0n[mk] ** 2).mean()
    assert math.isclose(out["loss_pose"].item(), ref, rel_tol=1e-5)
    assert set(out) == {"loss_pose", "loss"}  # ARD (λ = 0), velocity, acceleration: not computed
    m2 = make_m(compute_ard=False, loss_weights={"motion_velocity": 0.5, "acceleration": 0.25})
    out2 = m2.compute_losses(batch, t=t)
    d1, d2 = np.diff(x0n, 1, axis=1), np.diff(x0n, 2, axis=1)
    m1 = mk[:, 1:] & mk[:, :-1]
    m2_ = m1[:, 1:] & m1[:, :-1]
    assert math.isclose(out2["loss_motion_velocity"].item(), (d1[m1] ** 2).mean(), rel_tol=1e-5)
    assert math.isclose(out2["loss_acceleration"].item(), (d2[m2_] ** 2).mean(), rel_tol=1e-5)
    total = out2["loss_pose"] + 0.5 * out2["loss_motion_velocity"] + 0.25 * out2["loss_acceleration"]
    torch.testing.assert_close(out2["loss"], total)


def test_bone_loss_is_the_squared_bone_length_error_in_centimetres():
    """With the zero-initialised output layer M's x0 is the mean pose: ``loss_bone`` is the masked mean
    over frames and bones of ((|mean pose bone| − |take bone|) / 1 cm)², by NumPy."""
    torch.manual_seed(0)
    m = make_m(compute_ard=False, loss_weights={"bone": 2.0})
    batch = collate(toy_batches(2))
    out = m.compute_losses(batch, t=torch.tensor([3, 40]))
    mean = stats_of(toy_batches(4))["motion_mean"].reshape(skeleton.N_ROWS, 3)
    x, mk = batch["motion"].numpy().astype(np.float64), batch["mask"].numpy()

    def lengths(y):
        return np.stack([np.linalg.norm(y[..., c, :] - y[..., p, :], axis=-1) for p, c in skeleton.BONES], -1)

    ref = (((lengths(mean)[None, None] - lengths(x)) / 0.01) ** 2)[mk].mean()
    assert math.isclose(out["loss_bone"].item(), ref, rel_tol=1e-4)
    torch.testing.assert_close(out["loss"], out["loss_pose"] + 2.0 * out["loss_bone"])


def test_foot_loss_is_the_squared_pelvis_frame_foot_velocity_error():
    """``loss_foot``: the feet's velocity in the pelvis frame (read with NumPy's
    ``geometry.pelvis_frame``), M's mean-pose x0 against the take's, in cm/frame, squared and meaned over
    the valid frame pairs and the 18 foot coordinates."""
    from violin_lightning import geometry
    from violin_lightning.metrics.body import FOOT_JOINTS

    torch.manual_seed(0)
    m = make_m(compute_ard=False, loss_weights={"foot": 3.0})
    batch = collate(toy_batches(2))
    out = m.compute_losses(batch, t=torch.tensor([3, 40]))
    mean = stats_of(toy_batches(4))["motion_mean"].reshape(skeleton.N_ROWS, 3).astype(np.float64)
    x, mk = batch["motion"].numpy().astype(np.float64), batch["mask"].numpy()

    def feet(y):
        pose = geometry.pelvis_frame(y[..., : skeleton.J, :])
        R, o = pose[..., :3, :], pose[..., 3, :]
        return np.einsum("...ij,...ki->...kj", R, y[..., list(FOOT_JOINTS), :] - o[..., None, :])

    v_hat = np.diff(np.broadcast_to(feet(mean), (*x.shape[:2], 6, 3)), axis=1)
    v = np.diff(feet(x), axis=1)
    pairs = mk[:, 1:] & mk[:, :-1]
    ref = (((v_hat - v) / 0.01) ** 2)[pairs].mean()
    assert ref > 0
    assert math.isclose(out["loss_foot"].item(), ref, rel_tol=1e-4)
    torch.testing.assert_close(out["loss"], out["loss_pose"] + 3.0 * out["loss_foot"])
    assert "loss_foot" not in make_m(compute_ard=False).compute_losses(batch, t=torch.tensor([3, 40]))


def test_ard_loss_formula_and_timestep_weighting(a_ckpt):
    m = make_m(a_ckpt, lambda_ard=2.0)
    a = m.load_audio_generator()
    batch = collate(toy_batches(2))
    mask = batch["mask"]
    x0_hat = torch.randn(B, F, skeleton.N_ROWS, 3)
    t = torch.tensor([0, 49])
    pred = a.midi_from_motion(m.motion_normalizer.denormalize(x0_hat), mask=mask)
    d2 = ((pred - batch["midi"]) ** 2).sum(dim=(2, 3))
    ref = d2[mask].mean()
    torch.testing.assert_close(losses.ard_loss(m, x0_hat, batch["midi"], mask, t), ref)
    mw = make_m(a_ckpt, lambda_ard=2.0, ard_weighting="alpha_bar", ard_gamma=2.0)
    mw.load_audio_generator()
    ab = mw.diffusion.alphas_cumprod[t] ** 2
    ref_w = (d2 * ab[:, None])[mask].mean()
    torch.testing.assert_close(losses.ard_loss(mw, x0_hat, batch["midi"], mask, t), ref_w)
    # The total is L_pose + λ · L_ARD.
    out = m.compute_losses(batch, t=t)
    torch.testing.assert_close(out["loss"], out["loss_pose"] + 2.0 * out["loss_ard"])


def test_m_gets_gradient_from_ard_alone_and_a_none(a_ckpt):
    torch.manual_seed(0)
    m = make_m(a_ckpt, lambda_ard=1.0)
    m.load_audio_generator()
    with torch.no_grad():  # move the zero-initialised output layer away from 0 (as after training)
        m.net.out.weight.normal_(0, 0.1)
        for n, p in m.net.named_parameters():
            if "ada" in n:
                p.normal_(0, 0.1)
    out = m.compute_losses(collate(toy_batches(2)))
    out["loss_ard"].backward()  # L_ARD alone
    grads = {n: p.grad for n, p in m.named_parameters()}
    got = [n for n, g in grads.items() if g is not None and g.abs().sum() > 0]
    for part in ("net.out.weight", "net.motion_in.weight", "net.trunk.encoder.0.attn.qkv.weight",
                 "net.fusion.in_proj_weight", "net.time_embed.mlp.0.weight"):  # fmt: skip
        assert part in got, part
    a = m.audio_generator
    assert all(p.grad is None and not p.requires_grad for p in a.parameters())


# ---------------------------------------------------------------------------------- A's place in M


def test_a_is_borrowed_not_a_state(a_ckpt):
    m = make_m(a_ckpt, lambda_ard=1.0)
    a = m.load_audio_generator()
    ids = {id(p) for p in a.parameters()}
    assert not ids & {id(p) for p in m.parameters()}
    assert not any(k.startswith(("audio_generator", "_audio_generator")) for k in m.state_dict())
    assert all(not isinstance(mod, AudioGeneratorModule) for mod in m.modules())
    m.train()
    assert m.training and not a.training and all(not mod.training for mod in a.modules())
    # A moves with M (device and dtype).
    m.double()
    assert all(p.dtype == torch.float64 for p in a.parameters())
    m.float()
    assert all(p.dtype == torch.float32 for p in a.parameters())
    # The file's hash is recorded.
    assert m.hparams.a_sha256 == file_sha256(a_ckpt)


def test_fit_with_ema_keeps_a_frozen_and_out_of_checkpoint(a_ckpt, tmp_path):
    """λ > 0 with EMA: A bit-identical after several optimizer steps and validation swaps, A not in
    the optimizer, A stays eval, A's keys absent from M's checkpoint; validation samples with the
    EMA weights."""
    seen: dict = {}

    class Probe(MotionDiffusionModule):
        def on_train_batch_end(self, outputs, batch, batch_idx):
            if self.global_step == 1:
                seen["after_step1"] = self.net.out.weight.detach().clone()
            seen["live"] = self.net.out.weight.detach().clone()
            seen.setdefault("a_training", []).append(self.audio_generator.training)

        def validation_step(self, batch, batch_idx):
            seen.setdefault("val_weights", []).append(self.net.out.weight.detach().clone())
            seen.setdefault("val_stats_ok", []).append(bool(self.motion_normalizer.initialized))
            return super().validation_step(batch, batch_idx)

        def on_validation_epoch_end(self):
            super().on_validation_epoch_end()  # the scorer's measures are logged here
            seen.setdefault("val_metrics", []).append(
                {k: float(v) for k, v in self.trainer.callback_metrics.items() if k.startswith("val/")}
            )

    torch.manual_seed(0)
    m = Probe(
        d_model=16, n_heads=2, d_ff=32, n_enc=2, n_dec=1, dropout=0.0, n_performers=2, n_prev=N_PREV,
        n_mels=N_MELS, fps=FPS, timesteps=50, warmup_steps=1, lr=1e-2, val_sampler_steps=3,
        a_checkpoint=str(a_ckpt), lambda_ard=1.0, oracle_measures=False,
    )  # fmt: skip
    # decay = 1: the average stays at the weights after the first optimizer step.
    ema = EMAWeightAveraging(decay=1.0, use_buffers=False)
    tr = trainer(max_steps=6, val_check_interval=3, num_sanity_val_steps=1, callbacks=[ema])
    tr.fit(m, ToyDataModule())

    a = m.audio_generator
    ref = a_state(a_ckpt)
    for k, v in a.state_dict().items():
        assert torch.equal(v, ref[k]), k
    opt_ids = {id(p) for g in tr.optimizers[0].param_groups for p in g["params"]}
    assert not opt_ids & {id(p) for p in a.parameters()}
    assert not any(seen["a_training"])
    # Validation (steps 3 and 6) saw the EMA weights, i.e. the weights after step 1, while the live
    # weights had moved on; the sanity check ran with real statistics.
    assert all(seen["val_stats_ok"])
    for w in seen["val_weights"][1:]:
        assert torch.equal(w, seen["after_step1"])
    assert not torch.equal(seen["live"], seen["after_step1"])  # the live weights at step 6
    # At the end of training the callback copies the average into M.
    assert torch.equal(m.net.out.weight, seen["after_step1"])
    assert {"val/loss_pose", "val/l1", "val/dtw", "val/jerk", "val/ard"} <= set(seen["val_metrics"][-1])
    assert all(math.isfinite(v) for v in seen["val_metrics"][-1].values())

    path = tmp_path / "m.ckpt"
    tr.save_checkpoint(path)
    ck = torch.load(path, weights_only=False)
    for key in ("state_dict", "current_model_state"):
        assert key in ck
        assert not any("audio_generator" in k for k in ck[key]), key
    assert ck[A_REF_KEY] == {"path": str(a_ckpt), "sha256": file_sha256(a_ckpt)}
    assert ck["hyper_parameters"]["a_sha256"] == file_sha256(a_ckpt)
    assert "motion_normalizer.mean" in ck["state_dict"]

    # Generation from the checkpoint alone: no data module, A not loaded until needed.
    g = MotionDiffusionModule.load_from_checkpoint(path, map_location="cpu")
    assert g.audio_generator is None and bool(g.motion_normalizer.initialized)
    batch = collate(toy_batches(2))
    x = g.sample(batch["mel"], batch["performer"], batch["prev"], batch["prev_mask"], steps=3)
    assert x.shape == (B, F, skeleton.N_ROWS, 3) and torch.isfinite(x).all()
    g.load_audio_generator()  # restored from A's own file, hash checked
    for k, v in g.audio_generator.state_dict().items():
        assert torch.equal(v, ref[k]), k


# ---------------------------------------------------------------------------------- when A is needed


def test_missing_a_is_a_clear_error_at_fit_start(tmp_path):
    m = make_m(None, compute_ard=True)
    with pytest.raises(FileNotFoundError, match="make train-a"):
        trainer(max_steps=1).fit(m, ToyDataModule())
    m = make_m(tmp_path / "nope.ckpt", compute_ard=False, lambda_ard=0.5)
    with pytest.raises(FileNotFoundError, match="does not exist.*make train-a"):
        trainer(max_steps=1).fit(m, ToyDataModule())

    # λ = 0 now, but a callback will raise it later (as TwoPhaseFineTuning does): A is needed from
    # the start, not at the phase switch.
    class LaterLambda(L.Callback):
        lambda_ard = 1.0

    m = make_m(None, compute_ard=False, lambda_ard=0.0)
    with pytest.raises(FileNotFoundError, match="make train-a"):
        trainer(max_steps=1, callbacks=[LaterLambda()]).fit(m, ToyDataModule())


def test_no_a_needed_without_ard(tmp_path):
    m = make_m(None, compute_ard=False, lambda_ard=0.0)
    trainer(max_steps=2, val_check_interval=2).fit(m, ToyDataModule())
    assert m.audio_generator is None


def test_layout_mismatch_and_changed_a_are_refused(a_ckpt, tmp_path):
    # A was trained at 30 fps; data and M at 25 fps.
    m = make_m(a_ckpt, fps=25.0)
    with pytest.raises(LayoutMismatchError, match="fps"):
        trainer(max_steps=1).fit(m, ToyDataModule(fps=25.0))
    # M's config disagrees with the data module.
    m = make_m(None, compute_ard=False, pitch_max=90)
    with pytest.raises(ValueError, match="pitch_max"):
        trainer(max_steps=1).fit(m, ToyDataModule())
    # Another file at the recorded path: refused by hash.
    m = make_m(a_ckpt, a_sha256="0" * 64)
    with pytest.raises(ValueError, match="sha256"):
        m.load_audio_generator()


# ---------------------------------------------------------------------------------- training and sampling


def test_overfit_single_batch():
    torch.manual_seed(0)
    m = make_m(compute_ard=False, lr=1e-2)
    batch = collate(toy_batches(2))
    g = torch.Generator().manual_seed(0)
    t_fix = torch.tensor([5, 30])
    noise_fix = torch.randn(B, F, skeleton.N_ROWS, 3, generator=g)
    before = m.compute_losses(batch, t=t_fix, noise=noise_fix)["loss_pose"].item()
    opt = m.configure_optimizers()["optimizer"]
    for _ in range(50):
        opt.zero_grad()
        m.compute_losses(batch, generator=g)["loss"].backward()
        opt.step()
    after = m.compute_losses(batch, t=t_fix, noise=noise_fix)["loss_pose"].item()
    assert after < 0.2 * before, (before, after)


def test_sample_at_init_is_mean_pose_and_constraint_holds():
    m = make_m(compute_ard=False)
    batch = collate(toy_batches(2))
    # Zero-initialised output: x0_hat = 0 in normalised space, i.e. the mean pose, for any noise.
    x = m.sample(batch["mel"], batch["performer"], steps=4, generator=torch.Generator().manual_seed(0))
    mean = torch.tensor(stats_of(toy_batches(4))["motion_mean"])
    torch.testing.assert_close(x, mean.expand_as(x), rtol=1e-5, atol=1e-6)
    x = m.sample(batch["mel"], batch["performer"], sampler="ddpm")
    torch.testing.assert_close(x, mean.expand_as(x), rtol=1e-5, atol=1e-6)
    # DDPM takes steps too: the chain respaced to 4 of M's 50 timesteps, one network evaluation each.
    calls = []
    x = m.sample(batch["mel"], batch["performer"], sampler="ddpm", steps=4, on_step=lambda: calls.append(1))
    torch.testing.assert_close(x, mean.expand_as(x), rtol=1e-5, atol=1e-6)
    assert len(calls) == m.sampling_evaluations("ddpm", 4) == 4
    # A constraint in metres holds exactly where its mask is set.
    cmask = torch.zeros(1, F, 1, 1, dtype=torch.bool)
    cmask[:, :3] = True
    x = m.sample(batch["mel"], batch["performer"], steps=4, constraint=(cmask, batch["motion"]))
    torch.testing.assert_close(x[:, :3], batch["motion"][:, :3], rtol=1e-5, atol=1e-5)
    assert m.training  # sample() restores the mode


def test_prefix_and_performer_condition_the_output():
    torch.manual_seed(0)
    m = make_m(compute_ard=False).eval()
    with torch.no_grad():
        m.net.out.weight.normal_(0, 0.1)
        for n, p in m.net.named_parameters():
            if "ada" in n:
                p.normal_(0, 0.1)
    batch = collate(toy_batches(2))
    x0, mel, prev, _, mask = losses.normalized_inputs(m, batch)
    t = torch.tensor([10, 10])
    xt = torch.randn_like(x0)
    on = torch.ones(B, N_PREV, dtype=torch.bool)
    base = m(xt, t, mel, batch["performer"], prev, on, mask)
    assert (m(xt, t, mel, batch["performer"], prev * 0 + 3, on, mask) - base).abs().max() > 1e-4
    # An absent prefix (prev_mask False) is ignored whatever its values.
    off = torch.zeros(B, N_PREV, dtype=torch.bool)
    torch.testing.assert_close(
        m(xt, t, mel, batch["performer"], prev, off, mask),
        m(xt, t, mel, batch["performer"], prev * 7, off, mask),
    )
    assert (m(xt, t, mel, 1 - batch["performer"], prev, on, mask) - base).abs().max() > 1e-4
    with pytest.raises(ValueError, match="performer"):
        m(xt, t, mel, torch.tensor([0, 2]), prev, on, mask)


def test_resume_with_ema_restores_a_from_its_own_file(a_ckpt, tmp_path):
    torch.manual_seed(0)
    m = make_m(a_ckpt, lambda_ard=1.0)
    tr = trainer(max_steps=2, callbacks=[EMAWeightAveraging(decay=0.5, use_buffers=False)])
    tr.fit(m, ToyDataModule())
    path = tmp_path / "m.ckpt"
    tr.save_checkpoint(path)
    m2 = make_m(a_ckpt, lambda_ard=1.0)
    tr2 = trainer(max_steps=4, callbacks=[EMAWeightAveraging(decay=0.5, use_buffers=False)])
    tr2.fit(m2, ToyDataModule(), ckpt_path=path)
    assert tr2.global_step == 4
    ref = a_state(a_ckpt)
    assert all(torch.equal(v, ref[k]) for k, v in m2.audio_generator.state_dict().items())
    # A checkpoint that was trained against another A: refused on resume, a warning otherwise.
    ck = torch.load(path, weights_only=False)
    ck[A_REF_KEY]["sha256"] = "f" * 64
    bad = tmp_path / "bad.ckpt"
    torch.save(ck, bad)
    with pytest.raises(ValueError, match="trained against A"):
        trainer(max_steps=5).fit(make_m(a_ckpt, lambda_ard=1.0), ToyDataModule(), ckpt_path=bad)
    m3 = make_m(a_ckpt)
    m3.load_audio_generator()
    with pytest.warns(UserWarning, match="trained against A"):
        m3.on_load_checkpoint(ck)
