"""The paper's two-phase schedule for M, decided by ``global_step``.

Phase 1 trains with ``L_pose`` alone (λ_ARD = 0); from ``switch_step`` on, phase 2 trains with
``L_pose + λ_ARD · L_ARD``. The phase is a pure function of ``trainer.global_step`` and
``switch_step``; λ always comes from the config. So:

* a **resume** of the same run (``ckpt_path=.../last.ckpt``) continues exactly where it stopped,
  in whichever phase that was;
* a **branch** — a phase-2 arm started from ``phase1-end.ckpt`` with its own λ — restores model,
  optimizer, EMA and step from that checkpoint and goes on in phase 2 with the arm's λ; the log
  says that it branched and which λ the checkpoint's run had.

At the boundary the callback writes ``phase1-end.ckpt`` next to the other checkpoints and links it
from a stable path (``runs/m/phase1-end.ckpt`` by default) that the ablation finds.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import Callback

from violin_lightning import utils

log = logging.getLogger(__name__)

PHASE1_CKPT = "phase1-end.ckpt"


class TwoPhaseFineTuning(Callback):
    """Switch M from phase 1 (λ_ARD = 0) to phase 2 (λ_ARD = ``lambda_ard``) at ``switch_step``.

    Args:
        switch_step: ``global_step`` at which phase 2 starts (paper: 300 000).
        lambda_ard: λ_ARD of phase 2 (from the config; the λ = 0 arm is the ablation baseline).
        reset_optimizer: re-create the optimizer and learning-rate schedule when phase 2 starts.
        link: stable path linked to ``phase1-end.ckpt`` (None: no link).
    """

    def __init__(
        self,
        switch_step: int,
        lambda_ard: float,
        reset_optimizer: bool = False,
        link: str | None = None,
    ) -> None:
        if switch_step < 0:
            raise ValueError(f"switch_step must be >= 0, got {switch_step}")
        if not float(lambda_ard) >= 0.0:  # also refuses NaN
            raise ValueError(f"TwoPhaseFineTuning: lambda_ard must be >= 0, got {lambda_ard}")
        self.switch_step = int(switch_step)
        self.lambda_ard = float(lambda_ard)
        self.reset_optimizer = bool(reset_optimizer)
        self.link = link
        self._restored: dict | None = None
        self._phase2_started = False
        self.phase1_path: Path | None = None

    # --- state ----------------------------------------------------------------------------

    @property
    def state_key(self) -> str:
        return self._generate_state_key(switch_step=self.switch_step)

    def state_dict(self) -> dict[str, Any]:
        return {"switch_step": self.switch_step, "lambda_ard": self.lambda_ard}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._restored = dict(state_dict)

    def phase(self, global_step: int) -> int:
        return 2 if global_step >= self.switch_step else 1

    def lambda_at(self, global_step: int) -> float:
        return self.lambda_ard if self.phase(global_step) == 2 else 0.0

    # --- hooks ----------------------------------------------------------------------------

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not hasattr(pl_module, "lambda_ard"):
            raise TypeError(f"{type(pl_module).__name__} has no 'lambda_ard' for TwoPhaseFineTuning to set")

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # The training state (global_step) is restored after on_fit_start, before on_train_start.
        step = trainer.global_step
        if not hasattr(pl_module, "lambda_ard"):
            raise TypeError(f"{type(pl_module).__name__} has no 'lambda_ard' for TwoPhaseFineTuning to set")
        if self._restored is not None:
            old = self._restored.get("lambda_ard")
            if self.phase(step) == 2 and step == self.switch_step and old is not None and old != self.lambda_ard:
                log.info(
                    "branching at step %d from a phase-1 checkpoint: phase 2 with λ_ARD=%g (the "
                    "checkpoint's run had %g)",
                    step, self.lambda_ard, old,
                )  # fmt: skip
            elif old is not None and old != self.lambda_ard:
                log.info("resumed at step %d (phase %d) with λ_ARD=%g; the checkpoint had %g",
                         step, self.phase(step), self.lambda_ard, old)  # fmt: skip
            else:
                log.info("resumed at step %d in phase %d (λ_ARD=%g)", step, self.phase(step), self.lambda_at(step))
        self._phase2_started = self.phase(step) == 2 and step > self.switch_step
        pl_module.lambda_ard = self.lambda_at(step)

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        step = trainer.global_step
        lam = self.lambda_at(step)
        if self.phase(step) == 2 and not self._phase2_started:
            self._phase2_started = True
            log.info("phase 2 starts at step %d with λ_ARD=%g", step, lam)
            if self.reset_optimizer:
                trainer.strategy.setup_optimizers(trainer)
                log.info("optimizer and learning-rate schedule reset for phase 2")
        pl_module.lambda_ard = lam
        # The module logs train/lambda_ard with its losses; the phase is logged here.
        pl_module.log("train/phase", float(self.phase(step)), on_step=True, on_epoch=False)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        if trainer.global_step == self.switch_step and self.switch_step > 0:
            self._save_phase1(trainer)

    def _save_phase1(self, trainer: L.Trainer) -> None:
        ckpt_cb = trainer.checkpoint_callback
        dirpath = Path(ckpt_cb.dirpath) if ckpt_cb is not None and ckpt_cb.dirpath else Path(trainer.default_root_dir)
        path = dirpath / PHASE1_CKPT
        trainer.save_checkpoint(path)
        self.phase1_path = path
        if trainer.is_global_zero:
            log.info("phase 1 ends at step %d: %s", trainer.global_step, path)
            if self.link:
                utils.link_stable(path, Path(self.link))
                log.info("linked %s -> %s", self.link, path)
