"""Train the smoke experiment's M or A on CPU with 1 or more processes, then validate; for tests/test_ddp.py.

    python tests/ddp_worker.py --task m --devices 2 --root DIR --out DIR [--steps 20] [override ...]

The config is ``conf/train_<task>.yaml`` with ``experiment=smoke`` (composed as the tests compose it,
every path under ``--root``); ``--devices 2`` trains with Lightning's ``strategy="ddp"`` (gloo on CPU:
Lightning starts the second process by running this script again). The global batch is
``data.batch_size`` whatever the device count. Rank 0 writes ``params0.pt`` and ``params.pt`` (the state dict at the
start and after ``--steps`` steps) and ``metrics.json`` (``trainer.validate`` on the whole validation split); every
rank writes ``val_index_rank<r>.json`` (the windows it validated) and ``train_index_rank<r>.json``
(the global sample numbers it trained on, per step).

:class:`RecordTestWindows` is a callback for ``violin-evaluate`` (``+callbacks.record._target_=...``):
every rank writes the windows it scored in each test run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import lightning as L

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


class RecordTestWindows(L.Callback):
    """The windows (``batch["index"]``) each test run scored on this rank, written after every run to
    ``<out>/test_index_rank<global rank>.json`` as ``[[module class, [index, ...]], ...]``."""

    def __init__(self, out: str) -> None:
        self.out, self.runs = Path(out), []

    def on_test_epoch_start(self, trainer, pl_module) -> None:
        self.runs.append([type(pl_module).__name__, []])

    def on_test_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
        self.runs[-1][1].extend(batch["index"].tolist())

    def on_test_end(self, trainer, pl_module) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / f"test_index_rank{trainer.global_rank}.json").write_text(json.dumps(self.runs))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", choices=("m", "a"), required=True)
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--root", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()

    import hydra
    import torch

    from tests.conftest import compose_config

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = compose_config(f"train_{args.task}", Path(args.root), list(args.overrides))

    class Record(L.Callback):
        def __init__(self) -> None:
            self.train: list[list[int]] = []
            self.val: list[int] = []

        def on_train_start(self, trainer, pl_module) -> None:
            if trainer.global_rank == 0:
                torch.save({k: v.detach().clone() for k, v in pl_module.state_dict().items()}, out / "params0.pt")

        def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
            self.train.append(batch["index"].tolist())

        def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0) -> None:
            self.val.extend(batch["index"].tolist())

    L.seed_everything(int(cfg.seed))
    dm = hydra.utils.instantiate(cfg.data)
    model = hydra.utils.instantiate(cfg.model)
    rec = Record()
    ddp = args.devices > 1
    trainer = L.Trainer(
        accelerator="cpu", devices=args.devices, strategy="ddp" if ddp else "auto", use_distributed_sampler=False,
        precision=cfg.trainer.precision, gradient_clip_val=cfg.trainer.gradient_clip_val, max_steps=args.steps,
        max_epochs=-1, val_check_interval=10 * args.steps, check_val_every_n_epoch=None, num_sanity_val_steps=0,
        limit_val_batches=1.0, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, callbacks=[rec], default_root_dir=str(out / "lightning"),
    )  # fmt: skip
    trainer.fit(model, datamodule=dm)
    rank = trainer.global_rank
    (out / f"train_index_rank{rank}.json").write_text(json.dumps(rec.train))
    if rank == 0:
        torch.save({k: v.detach().clone() for k, v in model.state_dict().items()}, out / "params.pt")
    rec.val = []
    trainer.validate(model, datamodule=dm, verbose=False)
    (out / f"val_index_rank{rank}.json").write_text(json.dumps(rec.val))
    if rank == 0:
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
        (out / "metrics.json").write_text(json.dumps(metrics, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
