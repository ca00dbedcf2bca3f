"""``make gpu-check``: the paper config's first training steps at full size, with step time, memory and MFU.

It composes ``train_m experiment=paper`` (batch 260, 8 s windows at 60 fps, T = 1000, the 5 + 4
layer trunk at our widths), builds M and a paper-size A (untrained: the check measures cost, not
quality), and times optimizer steps on random batches of the real shapes in phase 1 (L_pose) and
phase 2 (L_pose + λ·L_ARD through the frozen A). No dataset is needed. Prints one JSON line per
phase: ms/step, windows/s, peak memory, the step's FLOPs (forward + backward, counted by
``torch.utils.flop_counter``) and the MFU: achieved FLOP/s as a share of a large matmul's FLOP/s
measured in the same run at the same precision (bf16 under ``bf16-mixed``, else fp32). Keep it under
5 minutes: ``--steps`` defaults to 20.

    python -m violin_lightning.commands.gpu_check [--steps 20] [--batch 260] [--device cuda] [--precision bf16-mixed]

The builders here (:func:`build`, :func:`random_batch`, :func:`step_flops`, :func:`matmul_peak`) are
also what ``benchmarks/bench_train.py`` measures with.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from violin_lightning import skeleton
from violin_lightning.config import CONFIG_PATH


def compose_task(task: str, experiment: str, overrides: list[str] | None = None) -> DictConfig:
    """``train_<task> experiment=<experiment>`` composed (outputs to ``.``)."""
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose(f"train_{task}",
                       overrides=[f"experiment={experiment}", "paths.output_dir=.", *(overrides or [])])


def _identity_stats(module: torch.nn.Module, n_mels: int | None = None) -> None:
    """Every normaliser of ``module`` at identity (an untrained model: the check measures cost)."""
    if hasattr(module, "set_stats") and n_mels is not None:  # M
        module.set_stats({"motion_mean": torch.zeros(skeleton.N_ROWS, 3), "motion_std": torch.ones(skeleton.N_ROWS, 3),
                          "mel_mean": torch.zeros(n_mels), "mel_std": torch.ones(n_mels)})  # fmt: skip
        return
    for mod in module.modules():  # A's normalisers (input and, when used, velocity and string features)
        if hasattr(mod, "set_stats") and hasattr(mod, "mean") and mod is not module:
            mod.set_stats(torch.zeros_like(mod.mean), torch.ones_like(mod.std))


def build(task: str, cfg: DictConfig, device: torch.device | str = "cpu") -> torch.nn.Module:
    """M (``task="m"``, phase 1: no A attached, ``compute_ard`` off) or A (``"a"``) of ``cfg``'s widths,
    untrained, normalisers at identity, on ``device``."""
    import hydra

    if task == "m":
        mod = hydra.utils.instantiate(cfg.model, a_checkpoint=None, compute_ard=False)
        _identity_stats(mod, int(cfg.data.n_mels))
    else:
        mod = hydra.utils.instantiate(cfg.model)
        _identity_stats(mod)
    return mod.to(device)


def random_batch(cfg: DictConfig, batch: int, device: torch.device | str = "cpu", seed: int = 0) -> dict:
    """A batch of the data contract's shapes at ``cfg``'s window, mels, prefix and pitch range."""
    B, F, n_mels, n_prev = int(batch), int(cfg.data.window), int(cfg.data.n_mels), int(cfg.data.n_prev)
    P = int(cfg.data.pitch_max) - int(cfg.data.pitch_min) + 1
    n_perf = int(cfg.model.get("n_performers", 6))
    g = torch.Generator(device="cpu").manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    b = {
        "motion": r(B, F, skeleton.N_ROWS, 3) * 0.1, "prev": r(B, n_prev, skeleton.N_ROWS, 3) * 0.1,
        "prev_mask": torch.ones(B, n_prev, dtype=torch.bool), "mel": r(B, F, n_mels),
        "midi": (torch.rand(B, F, 3, P, generator=g) > 0.97).float(),
        "performer": torch.randint(0, n_perf, (B,), generator=g),
        "mask": torch.ones(B, F, dtype=torch.bool),
    }  # fmt: skip
    return {k: v.to(device) for k, v in b.items()}


def loss_fn(task: str, module: torch.nn.Module, lambda_ard: float = 0.0) -> Callable[[dict], torch.Tensor]:
    """The training loss of one batch, as the module's ``training_step`` computes it (without logging)."""
    if task == "m":
        return lambda b: module.compute_losses(b, lambda_ard=lambda_ard)["loss"]
    return lambda b: module._step(b)[1]["loss"]


def _register_cpu_attention_flops() -> None:
    """``torch.utils.flop_counter`` counts the CUDA attention kernels but not the CPU one
    (``_scaled_dot_product_flash_attention_for_cpu``), which every ``nn.MultiheadAttention`` on the CPU
    runs: count it with the same formulas (4·B·H·L·S·E forward, 2.5× that backward)."""
    from torch.utils import flop_counter as fc

    aten = torch.ops.aten
    fwd = aten._scaled_dot_product_flash_attention_for_cpu
    bwd = aten._scaled_dot_product_flash_attention_for_cpu_backward
    if fwd in fc.flop_registry or fwd.default in fc.flop_registry:
        return

    @fc.register_flop_formula(fwd)
    def _fwd(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
        return fc.sdpa_flop_count(query_shape, key_shape, value_shape)

    @fc.register_flop_formula(bwd)
    def _bwd(grad_out_shape, query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
        return fc.sdpa_backward_flop_count(grad_out_shape, query_shape, key_shape, value_shape)


def step_flops(loss: Callable[[dict], torch.Tensor], batch: dict) -> int:
    """FLOPs of one training step's forward and backward (matmuls, convolutions and attention: what
    ``torch.utils.flop_counter`` counts; elementwise work is not counted)."""
    from torch.utils.flop_counter import FlopCounterMode

    _register_cpu_attention_flops()
    with FlopCounterMode(display=False) as fc:
        loss(batch).backward()
    return int(fc.get_total_flops())


def matmul_peak(device: torch.device | str = "cpu", n: int = 2048, dtype: torch.dtype = torch.float32,
                repeats: int = 5) -> float:
    """FLOP/s of a large ``n × n`` matmul on ``device`` at ``dtype``: the best of ``repeats`` (after a
    warm-up), the yardstick of the MFU."""
    dev = torch.device(device)
    a, b = torch.randn(n, n, device=dev, dtype=dtype), torch.randn(n, n, device=dev, dtype=dtype)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda *_: None)
    k = 20 if dev.type == "cuda" else 1
    best = float("inf")
    for i in range(repeats + 1):
        sync()
        t0 = time.perf_counter()
        for _ in range(k):
            a @ b
        sync()
        if i:
            best = min(best, (time.perf_counter() - t0) / k)
    return 2 * n**3 / best


def _sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def check(steps: int = 20, batch: int | None = None, device: str = "cuda", precision: str = "bf16-mixed",
          overrides: list[str] | None = None) -> list[dict]:
    cfg, cfg_a = compose_task("m", "paper", overrides), compose_task("a", "paper", overrides)
    dev = torch.device(device)
    B, F = int(batch or cfg.data.batch_size), int(cfg.data.window)
    m = build("m", cfg, dev)
    m.apply_compile()  # model.compile=true compiles the trunk, as the Trainer's setup does
    m.set_audio_generator(build("a", cfg_a))
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-4)
    data = random_batch(cfg, B, dev)
    amp = precision.startswith("bf16") and dev.type == "cuda"
    peak = matmul_peak(dev, 8192 if dev.type == "cuda" else 2048, torch.bfloat16 if amp else torch.float32)
    results = []
    for phase, lam in ((1, 0.0), (2, float(cfg.model.lambda_ard) or 1.0)):
        m.train()
        loss_of = loss_fn("m", m, lam)

        def step(loss_of=loss_of) -> torch.Tensor:
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
                loss = loss_of(data)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return loss

        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            flops = step_flops(loss_of, data)
        opt.zero_grad(set_to_none=True)
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats(dev)
            torch.cuda.synchronize(dev)
        times = []
        for i in range(steps + 2):
            t0 = time.perf_counter()
            loss = step()
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
            if i >= 2:  # two warm-up steps
                times.append(time.perf_counter() - t0)
        ms = 1000 * sorted(times)[len(times) // 2]
        res = {"phase": phase, "lambda_ard": lam, "batch": B, "frames": F, "ms_per_step": _sig(ms),
               "windows_per_s": round(B / (ms / 1000), 1), "loss": float(loss),
               "peak_mem_gib": round(torch.cuda.max_memory_allocated(dev) / 2**30, 2) if dev.type == "cuda" else None,
               "gflop_per_step": _sig(flops / 1e9), "achieved_tflops": _sig(flops / (ms / 1000) / 1e12),
               "matmul_peak_tflops": _sig(peak / 1e12), "mfu": _sig(flops / (ms / 1000) / peak),
               "device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
               "precision": precision}  # fmt: skip
        print(json.dumps(res), flush=True)
        results.append(res)
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=20, help="timed steps per phase (default 20)")
    p.add_argument("--batch", type=int, default=None, help="batch size (default: the paper's 260)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--precision", default="bf16-mixed", help="bf16-mixed (GPU) or 32-true")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for train_m/train_a")
    a = p.parse_args(argv)
    if a.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu-check: no CUDA device here; run it where a GPU is available (or pass --device cpu --batch 2)")
        return 2
    check(a.steps, a.batch, a.device, a.precision, a.overrides)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
