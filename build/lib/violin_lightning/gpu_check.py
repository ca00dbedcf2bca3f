"""``make gpu-check``: the paper config's first training steps at full size, with step time and memory.

It composes ``train_m experiment=paper`` (batch 260, 8 s windows at 60 fps, T = 1000, the 5 + 4
layer trunk at our widths), builds M and a paper-size A (untrained: the check measures cost, not
quality), and times optimizer steps on random batches of the real shapes in phase 1 (L_pose) and
phase 2 (L_pose + λ·L_ARD through the frozen A). No dataset is needed. Prints one line per phase:
ms/step, windows/s and peak GPU memory. Keep it under 5 minutes: ``--steps`` defaults to 20.

    python -m violin_lightning.gpu_check [--steps 20] [--batch 260] [--device cuda] [--precision bf16-mixed]
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from hydra import compose, initialize_config_dir

from violin_lightning import skeleton
from violin_lightning.train import CONFIG_PATH


def _batch(B: int, F: int, n_mels: int, P: int, n_prev: int, n_perf: int, device) -> dict:
    g = torch.Generator(device="cpu").manual_seed(0)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    midi = (torch.rand(B, F, 3, P, generator=g) > 0.97).float()
    b = {
        "motion": r(B, F, skeleton.N_ROWS, 3) * 0.1, "prev": r(B, n_prev, skeleton.N_ROWS, 3) * 0.1,
        "prev_mask": torch.ones(B, n_prev, dtype=torch.bool), "mel": r(B, F, n_mels),
        "midi": midi, "performer": torch.randint(0, n_perf, (B,), generator=g),
        "mask": torch.ones(B, F, dtype=torch.bool),
    }  # fmt: skip
    return {k: v.to(device) for k, v in b.items()}


def check(steps: int = 20, batch: int | None = None, device: str = "cuda", precision: str = "bf16-mixed",
          overrides: list[str] | None = None) -> list[dict]:
    import hydra


    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("train_m", overrides=["experiment=paper", "paths.output_dir=.", *(overrides or [])])
        cfg_a = compose("train_a", overrides=["experiment=paper", "paths.output_dir=.", *(overrides or [])])
    dev = torch.device(device)
    B = int(batch or cfg.data.batch_size)
    F, n_mels, n_prev = int(cfg.data.window), int(cfg.data.n_mels), int(cfg.data.n_prev)
    P = int(cfg.data.pitch_max) - int(cfg.data.pitch_min) + 1
    m = hydra.utils.instantiate(cfg.model, a_checkpoint=None, compute_ard=False)
    a = hydra.utils.instantiate(cfg_a.model)
    ident = {"motion_mean": torch.zeros(skeleton.N_ROWS, 3), "motion_std": torch.ones(skeleton.N_ROWS, 3),
             "mel_mean": torch.zeros(n_mels), "mel_std": torch.ones(n_mels)}  # fmt: skip
    m.set_stats(ident)
    for mod in a.modules():  # A's normalisers (input and, when used, velocity features) at identity
        if hasattr(mod, "set_stats") and hasattr(mod, "mean") and mod is not a:
            mod.set_stats(torch.zeros_like(mod.mean), torch.ones_like(mod.std))
    m.to(dev)
    m.set_audio_generator(a)
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=1e-4)
    data = _batch(B, F, n_mels, P, n_prev, int(cfg.model.n_performers), dev)
    amp = precision.startswith("bf16") and dev.type == "cuda"
    results = []
    for phase, lam in ((1, 0.0), (2, float(cfg.model.lambda_ard) or 1.0)):
        m.train()
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats(dev)
            torch.cuda.synchronize(dev)
        times = []
        for i in range(steps + 2):
            t0 = time.perf_counter()
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
                loss = m.compute_losses(data, lambda_ard=lam)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
            if i >= 2:  # two warm-up steps
                times.append(time.perf_counter() - t0)
        ms = 1000 * sorted(times)[len(times) // 2]
        res = {"phase": phase, "lambda_ard": lam, "batch": B, "frames": F, "ms_per_step": round(ms, 1),
               "windows_per_s": round(B / (ms / 1000), 1), "loss": float(loss),
               "peak_mem_gib": round(torch.cuda.max_memory_allocated(dev) / 2**30, 2) if dev.type == "cuda" else None,
               "device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu", "precision": precision}  # fmt: skip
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
