"""Training throughput of M and A at the demo's and the paper's widths, on the CPU.

For each model (M, A) and width (``experiment=demo``, ``experiment=paper``; a small batch, so that the
paper's widths fit 2 cores), one table line:

* **ms/step and samples/s** of a plain PyTorch loop over the module: ``zero_grad``, the module's own
  loss (M: ``compute_losses`` in phase 1; A: its training step's loss), ``backward``, the Trainer's
  gradient clipping, the module's own optimizer and warm-up schedule (``configure_optimizers``);
* **GFLOP/step** of one forward and backward (``torch.utils.flop_counter``, with the CPU attention
  kernel counted: :func:`violin_lightning.commands.gpu_check.step_flops`), the **achieved GFLOP/s** and its
  share of the **matmul peak**: a 2048 × 2048 fp32 matmul timed in the same run
  (:func:`violin_lightning.commands.gpu_check.matmul_peak`);
* **the Trainer's overhead**: ``Trainer.fit`` with the experiment's trainer config, callbacks (EMA,
  two-phase, checkpoints, the pre-emption and non-finite guards, progress bar, LR monitor), metrics and
  TensorBoard logging, over the same module and the same batch, validation off
  (``limit_val_batches=0``), timed from the first step after the warm-up to the last, divided by the
  plain loop's time.

Targets: M at the paper's widths ≥ 50 % of the matmul peak; the Trainer ≤ 1.05× the plain loop. Where
one falls short, a profile says where the time goes: ``torch.profiler``'s top operators of the plain
step (the share of the peak), and Lightning's ``SimpleProfiler`` of the hooks (the overhead).

Every timing records the CPU share other processes used (``benchmarks.common``) and is repeated while
it is high; on a shared machine the numbers are contended, and the table says so.

Usage: ``python -m benchmarks.bench_train [--steps 10] [--tries 3] [--only m:paper a:demo]
[--batch-demo 8] [--batch-paper 2] [--no-profile] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.common import Timing, Window, fmt_share, measure

CASES = ("m:demo", "m:paper", "a:demo", "a:paper")
MFU_TARGET, OVERHEAD_TARGET = 0.50, 1.05
WARMUP = 2


def _optimizer(module):
    out = module.configure_optimizers()
    sched = out.get("lr_scheduler", {}).get("scheduler") if isinstance(out, dict) else None
    return (out["optimizer"] if isinstance(out, dict) else out), sched


class _SameBatch(torch.utils.data.Dataset):
    """The same pre-built batch, ``n`` times (``batch_size=None``: no collation)."""

    def __init__(self, batch: dict, n: int) -> None:
        self.batch, self.n = batch, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        return self.batch


def plain_loop(task: str, module, batch: dict, steps: int, clip: float | None, tries: int, max_other: float) -> Timing:
    from violin_lightning.commands.gpu_check import loss_fn

    module.train()
    loss_of = loss_fn(task, module)
    opt, sched = _optimizer(module)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss_of(batch).backward()
        if clip:
            torch.nn.utils.clip_grad_norm_(module.parameters(), clip)
        opt.step()
        if sched is not None:
            sched.step()

    for _ in range(WARMUP):
        step()

    def run() -> None:
        for _ in range(steps):
            step()

    return measure(run, max_other_share=max_other, tries=tries)


def trainer_fit(task: str, cfg, module, batch: dict, steps: int, out: Path, profiler: str | None = None) -> Timing:
    """``Trainer.fit`` with ``cfg``'s trainer, callbacks and logger on ``module``, timed over the steps
    after the warm-up (a callback starts and stops the clock at the batch boundaries)."""
    import hydra
    import lightning as L

    from violin_lightning import faults
    from violin_lightning.utils import instantiate_dict

    win, t = Window(), {}

    class Clock(L.Callback):
        def on_train_batch_start(self, trainer, pl_module, b, batch_idx):
            if trainer.global_step == WARMUP:
                win.start()

        def on_train_batch_end(self, trainer, pl_module, outputs, b, batch_idx):
            if trainer.global_step == WARMUP + steps:
                t["timing"] = win.stop()

    callbacks = [*instantiate_dict(cfg.get("callbacks")), Clock()]
    logger = instantiate_dict(cfg.get("logger"))
    trainer = hydra.utils.instantiate(cfg.trainer, max_steps=WARMUP + steps, limit_val_batches=0,
                                      logger=logger or False,
                                      callbacks=callbacks, enable_model_summary=False, default_root_dir=str(out),
                                      profiler=profiler, plugins=[faults.AtomicCheckpointIO()])  # fmt: skip
    loader = torch.utils.data.DataLoader(_SameBatch(batch, WARMUP + steps), batch_size=None)
    trainer.fit(module, train_dataloaders=loader)
    if profiler is not None:
        print(trainer.profiler.summary()[:4000])
    return t["timing"]


def torch_profile(task: str, module, batch: dict, top: int = 12) -> str:
    """``torch.profiler``'s top operators (self CPU time) of two plain training steps."""
    from torch.profiler import ProfilerActivity, profile

    from violin_lightning.commands.gpu_check import loss_fn

    loss_of = loss_fn(task, module)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(2):
            module.zero_grad(set_to_none=True)
            loss_of(batch).backward()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=top)


def bench_case(case: str, batch_size: int, steps: int, tries: int, max_other: float, peak: float, root: Path,
               profile: bool) -> dict:
    from violin_lightning.commands.gpu_check import build, compose_task, loss_fn, random_batch, step_flops

    task, exp = case.split(":")
    out = root / case.replace(":", "_")
    cfg = compose_task(task, exp, [f"paths.root_dir={out}", f"paths.output_dir={out}", "data.num_workers=0",
                                   "data.persistent_workers=false", "data.pin_memory=false", "trainer=cpu",
                                   *(["model.lambda_ard=0"] if task == "m" else [])])  # phase 1: no A  # fmt: skip
    torch.manual_seed(0)
    module = build(task, cfg)
    batch = random_batch(cfg, batch_size)
    module.train()
    flops = step_flops(loss_fn(task, module), batch)
    module.zero_grad(set_to_none=True)
    clip = cfg.trainer.get("gradient_clip_val")
    plain = plain_loop(task, module, batch, steps, clip, tries, max_other)
    fit = trainer_fit(task, cfg, module, batch, steps, out)
    ms, ms_fit = 1000 * plain.seconds / steps, 1000 * fit.seconds / steps
    res = {
        "case": case, "batch": batch_size, "frames": int(cfg.data.window), "d_model": int(cfg.model.d_model),
        "params_m": sum(p.numel() for p in module.parameters()) / 1e6, "ms_per_step": ms,
        "samples_per_s": batch_size / (ms / 1000), "gflop_per_step": flops / 1e9,
        "gflops": flops / 1e9 / (ms / 1000), "peak_share": flops / (ms / 1000) / peak, "trainer_ms_per_step": ms_fit,
        "trainer_overhead": ms_fit / ms, "plain_other_cpu": plain.other_cpu_share,
        "trainer_other_cpu": fit.other_cpu_share,
        "plain_tries": plain.tries,
    }  # fmt: skip
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in res.items()}), flush=True)
    if profile and task == "m" and exp == "paper" and res["peak_share"] < MFU_TARGET:
        print(f"--- {case}: {100 * res['peak_share']:.0f} % of the matmul peak (< {100 * MFU_TARGET:.0f} %): "
              "torch.profiler, top operators of two plain steps (self CPU time) ---")  # fmt: skip
        print(torch_profile(task, module, batch))
    if profile and res["trainer_overhead"] > OVERHEAD_TARGET:
        print(f"--- {case}: the Trainer at {res['trainer_overhead']:.3f}x the plain loop (> {OVERHEAD_TARGET}x): "
              "Lightning's SimpleProfiler of the same fit ---")  # fmt: skip
        trainer_fit(task, cfg, module, batch, steps, out / "profiled", profiler="simple")
    return res


def table(rows: list[dict], peak: float, peak_t: Timing) -> str:
    lines = [f"matmul peak (2048 × 2048 fp32, best of 5): {peak / 1e9:.1f} GFLOP/s ({fmt_share(peak_t)})", "",
             "| model @ widths | batch × frames | params | ms/step | samples/s | GFLOP/step | GFLOP/s | share of peak "
             "| Trainer ms/step | Trainer / plain | other CPU (plain, Trainer) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        task, exp = r["case"].split(":")
        lines.append(
            f"| {task.upper()} @ {exp} (d {r['d_model']}) | {r['batch']} × {r['frames']} | {r['params_m']:.2f} M "
            f"| {r['ms_per_step']:.1f} | {r['samples_per_s']:.1f} | {r['gflop_per_step']:.2f} | {r['gflops']:.1f} "
            f"| {100 * r['peak_share']:.0f} % | {r['trainer_ms_per_step']:.1f} | {r['trainer_overhead']:.3f}× "
            f"| {100 * r['plain_other_cpu']:.0f} %, {100 * r['trainer_other_cpu']:.0f} % |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=10, help="timed steps per loop (after 2 warm-up steps)")
    ap.add_argument("--tries", type=int, default=3,
                    help="repeats of the plain loop while other processes use too much CPU")
    ap.add_argument("--max-other-share", type=float, default=0.15)
    ap.add_argument("--only", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--batch-demo", type=int, default=8)
    ap.add_argument("--batch-paper", type=int, default=2)
    ap.add_argument("--no-profile", action="store_true", help="no profile where a target falls short")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    from violin_lightning.commands.gpu_check import matmul_peak

    t0 = time.time()
    box: dict = {}
    peak_t = measure(lambda: box.__setitem__("peak", matmul_peak("cpu", 2048)), max_other_share=a.max_other_share,
                     tries=a.tries)  # fmt: skip
    peak = box["peak"]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_train-") as tmp:
        for case in a.only:
            bs = a.batch_paper if case.endswith("paper") else a.batch_demo
            rows.append(bench_case(case, bs, a.steps, a.tries, a.max_other_share, peak, Path(tmp), not a.no_profile))
    print(table(rows, peak, peak_t))
    m_paper = [r for r in rows if r["case"] == "m:paper"]
    if m_paper:
        ok = m_paper[0]["peak_share"] >= MFU_TARGET
        print(f"M @ paper: {100 * m_paper[0]['peak_share']:.0f} % of the matmul peak (target ≥ "
              f"{100 * MFU_TARGET:.0f} %): "
              f"{'met' if ok else 'short'}")  # fmt: skip
    worst = max(rows, key=lambda r: r["trainer_overhead"])
    print(f"Trainer overhead: at most {worst['trainer_overhead']:.3f}× ({worst['case']}; target ≤ {OVERHEAD_TARGET}×): "
          f"{'met' if worst['trainer_overhead'] <= OVERHEAD_TARGET else 'short'}")  # fmt: skip
    print(f"total {time.time() - t0:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps({"matmul_peak_gflops": peak / 1e9, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
