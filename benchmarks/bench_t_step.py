"""T's training step on the CPU: how local attention and dropout are computed.

T (the transcriber) at the demo's sizes (``experiment=demo``: width, depth, window and batch) on a
random batch of its input and target shapes, one table line per way of computing it:

* ``attention``: ``masked``, a band mask over the whole window (``scaled_dot_product_attention``,
  whose attention dropout draws a random number for each of the ``L x L`` scores), or ``banded``,
  the band's ``2w + 1`` scores only (``skip_transformer.banded_attention``);
* ``dropout_kind``: ``torch`` (``nn.Dropout``, one Bernoulli draw per element) or ``bytes`` (the masks
  drawn as bytes, ``models/components/dropout.py``).

Each line: ms/step of a plain loop (forward, T's loss, backward, AdamW step), its ratio to the first
line's, and the share of the step spent drawing random numbers (``aten::bernoulli_`` and
``aten::random_`` in ``torch.profiler``). Target: the demo's configuration (banded, bytes) at most
0.65x the masked/torch step. Every timing records the CPU share of other processes and repeats
while it is high.

Usage: ``python -m benchmarks.bench_t_step [--steps 10] [--tries 3] [--json out.json] [overrides ...]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from benchmarks.common import fmt_share, measure

VARIANTS = (("masked", "torch"), ("banded", "torch"), ("masked", "bytes"), ("banded", "bytes"))
TARGET = 0.65
WARMUP = 2


def _module_and_batch(overrides: list[str], attention: str, dropout_kind: str):
    import hydra
    from hydra import compose, initialize_config_dir

    from violin_lightning.config import CONFIG_PATH

    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("train_t", overrides=["experiment=demo", "paths.output_dir=.", *overrides,
                                            f"model.attention={attention}",
                                            f"model.dropout_kind={dropout_kind}"])  # fmt: skip
    torch.manual_seed(0)
    module = hydra.utils.instantiate(cfg.model)
    n_mels, B, F = int(cfg.data.n_mels), int(cfg.data.batch_size), int(cfg.data.window)
    module.mel_normalizer.set_stats(torch.zeros(n_mels), torch.ones(n_mels))
    g = torch.Generator().manual_seed(0)
    midi = (torch.rand(B, F, 3, module.n_pitches, generator=g) < 0.05).float()
    batch = {"mel": torch.randn(B, F, n_mels, generator=g) - 6, "midi": midi,
             "mask": torch.ones(B, F, dtype=torch.bool)}
    return module, batch


def run_case(overrides: list[str], attention: str, dropout_kind: str, steps: int, tries: int) -> dict:
    module, batch = _module_and_batch(overrides, attention, dropout_kind)
    module.train()
    opt = torch.optim.AdamW(module.parameters(), lr=1e-3)

    def step():
        opt.zero_grad(set_to_none=True)
        _, losses = module._losses(batch)
        losses["loss"].backward()
        opt.step()

    for _ in range(WARMUP):
        step()
    t = measure(lambda: [step() for _ in range(steps)], tries=tries)
    with torch.profiler.profile() as prof:
        for _ in range(3):
            step()
    ev = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in ev)
    rng = sum(e.self_cpu_time_total for e in ev if e.key in ("aten::bernoulli_", "aten::random_"))
    return {"attention": attention, "dropout_kind": dropout_kind, "ms_per_step": 1e3 * t.seconds / steps,
            "rng_share": rng / max(total, 1e-9), "contention": fmt_share(t),
            "other_cpu_share": t.other_cpu_share}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--tries", type=int, default=3)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("overrides", nargs="*", help="Hydra overrides of train_t (after experiment=demo)")
    a = p.parse_args(argv)
    rows = [run_case(a.overrides, att, drop, a.steps, a.tries) for att, drop in VARIANTS]
    base = rows[0]["ms_per_step"]
    print(f"T's training step, experiment=demo {' '.join(a.overrides)} ({torch.get_num_threads()} threads)")
    print("| attention | dropout | ms/step | × masked/torch | random numbers | contention |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        r["ratio"] = r["ms_per_step"] / base
        print(f"| {r['attention']} | {r['dropout_kind']} | {r['ms_per_step']:.0f} | {r['ratio']:.2f} | "
              f"{100 * r['rng_share']:.0f} % | {r['contention']} |")  # fmt: skip
    demo = next(r for r in rows if (r["attention"], r["dropout_kind"]) == ("banded", "bytes"))
    ok = demo["ratio"] <= TARGET
    print(f"target: banded/bytes <= {TARGET}x masked/torch: {'met' if ok else 'NOT met'} ({demo['ratio']:.2f}x)")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
