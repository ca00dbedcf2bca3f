"""TwoPhaseFineTuning: phase by global_step, phase1-end.ckpt, branch and resume on a toy module."""

from __future__ import annotations

import logging

import lightning as L
import torch
from torch.utils.data import DataLoader, TensorDataset

from violin_lightning.callbacks.two_phase import PHASE1_CKPT, TwoPhaseFineTuning


class Toy(L.LightningModule):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Linear(3, 1)
        self.lambda_ard = 123.0  # overwritten by the callback
        self.seen: list[tuple[int, float]] = []

    def training_step(self, batch, batch_idx):
        # The batch is a pure function of the step (as ViolinDataModule's windows are), so a
        # resume mid-epoch sees what an uninterrupted run sees.
        g = torch.Generator().manual_seed(self.global_step)
        x = torch.randn(4, 3, generator=g)
        y = x.sum(1, keepdim=True)
        self.seen.append((self.global_step, self.lambda_ard))
        return ((self.w(x) - y) ** 2).mean() * (1 + self.lambda_ard)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def _loader():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 3, generator=g)
    return DataLoader(TensorDataset(x, x.sum(1, keepdim=True)), batch_size=4)


def _trainer(tmp_path, cb, max_steps):
    ckpt = L.pytorch.callbacks.ModelCheckpoint(dirpath=tmp_path / "ckpt", every_n_train_steps=1, save_last=True,
                                               save_top_k=-1)
    return L.Trainer(
        max_steps=max_steps, callbacks=[cb, ckpt], logger=False, enable_progress_bar=False,
        enable_model_summary=False, accelerator="cpu", default_root_dir=tmp_path,
    )  # fmt: skip


def test_phase_follows_global_step(tmp_path):
    cb = TwoPhaseFineTuning(switch_step=5, lambda_ard=0.3, link=str(tmp_path / "stable" / PHASE1_CKPT))
    model = Toy()
    _trainer(tmp_path, cb, 8).fit(model, _loader())
    assert model.seen == [(s, 0.0 if s < 5 else 0.3) for s in range(8)]
    phase1 = tmp_path / "ckpt" / PHASE1_CKPT
    assert phase1.is_file()
    assert (tmp_path / "stable" / PHASE1_CKPT).resolve() == phase1.resolve()
    state = torch.load(phase1, weights_only=False)
    assert state["global_step"] == 5
    assert state["callbacks"][cb.state_key] == {"switch_step": 5, "lambda_ard": 0.3}


def test_branch_from_phase1_continues_in_phase2_with_its_own_lambda(tmp_path, caplog):
    cb = TwoPhaseFineTuning(switch_step=4, lambda_ard=0.0)
    _trainer(tmp_path / "p1", cb, 4).fit(Toy(), _loader())
    phase1 = tmp_path / "p1" / "ckpt" / PHASE1_CKPT
    assert phase1.is_file()

    arm = TwoPhaseFineTuning(switch_step=4, lambda_ard=3.0)
    model = Toy()
    with caplog.at_level(logging.INFO, logger="violin_lightning.callbacks.two_phase"):
        _trainer(tmp_path / "arm", arm, 7).fit(model, _loader(), ckpt_path=phase1)
    assert model.seen == [(4, 3.0), (5, 3.0), (6, 3.0)]
    assert "branching at step 4" in caplog.text and "λ_ARD=3" in caplog.text
    # A branch does not overwrite the phase-1 checkpoint it came from.
    assert not (tmp_path / "arm" / "ckpt" / PHASE1_CKPT).exists()


def test_resume_is_identical_to_uninterrupted(tmp_path):
    torch.manual_seed(0)
    full = Toy()
    init = {k: v.clone() for k, v in full.state_dict().items()}
    _trainer(tmp_path / "full", TwoPhaseFineTuning(3, 1.0), 6).fit(full, _loader())

    part = Toy()
    part.load_state_dict(init)
    _trainer(tmp_path / "part", TwoPhaseFineTuning(3, 1.0), 2).fit(part, _loader())
    resumed = Toy()
    _trainer(tmp_path / "part", TwoPhaseFineTuning(3, 1.0), 6).fit(
        resumed, _loader(), ckpt_path=tmp_path / "part" / "ckpt" / "last.ckpt"
    )
    assert [s for s, _ in resumed.seen] == [2, 3, 4, 5]
    assert resumed.seen == full.seen[2:]
    for k, v in full.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[k], v, rtol=0, atol=0)


def test_reset_optimizer_recreates_optimizer(tmp_path):
    class Adam(Toy):
        def configure_optimizers(self):
            return torch.optim.Adam(self.parameters(), lr=0.01)

    cb = TwoPhaseFineTuning(switch_step=3, lambda_ard=1.0, reset_optimizer=True)
    model = Adam()
    trainer = _trainer(tmp_path, cb, 4)
    trainer.fit(model, _loader())
    # Adam's step count restarts at phase 2: one step after the reset.
    state = next(iter(trainer.optimizers[0].state.values()))
    assert int(state["step"]) == 1
