"""``make demo``: the whole experiment at demo scale on the synthetic violinist.

Stages (each skipped when its output exists, unless ``--force``):

1. data     synthesise the takes and prepare the feature cache
2. train-a  train A (motion -> MIDI), link ``runs/a/latest.ckpt``
3. judge-a  train a second A with another seed, link ``runs/a/judge.ckpt``
4. train-t  train T, the transcriber that guided generation reads the audio with, link ``runs/t/latest.ckpt``
5. ablate   train M phase 1 once, branch the λ_ARD arms from ``phase1-end.ckpt``, evaluate them with the
            guided rows
6. report   print the table and where the TensorBoard logs are

Usage: ``python -m violin_lightning.commands.demo [--experiment demo] [--force] [--only STAGE ...]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from violin_lightning.commands.ablate import _bin, ablate, run

STAGES = ("data", "train-a", "judge-a", "train-t", "ablate", "report")


def stage_data(overrides: list[str]) -> None:
    import hydra
    from hydra import compose, initialize_config_dir

    from violin_lightning.config import CONFIG_PATH

    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("train_a", overrides=[*overrides, "paths.output_dir=."])
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()


#: The demo's digests: each checkpoint's weights and the table, in the runs folder.
DIGESTS = "demo_digests.json"


def table_digest(text: str) -> str:
    """SHA-256 of a results table's text in every column but ``s/window`` (a timing, which no two runs share)."""
    import hashlib

    rows = [ln for ln in text.splitlines() if ln.startswith("|")]
    if not rows:
        return hashlib.sha256(text.encode()).hexdigest()
    head = [c.strip() for c in rows[0].strip("|").split("|")]
    drop = {i for i, c in enumerate(head) if c == "s/window"}
    kept = ["|".join(c.strip() for i, c in enumerate(r.strip("|").split("|")) if i not in drop) for r in rows]
    return hashlib.sha256("\n".join(kept).encode()).hexdigest()


def write_digests(runs: Path, table: Path) -> dict[str, str]:
    """``runs/demo_digests.json``: the state-dict digest (:func:`~violin_lightning.checkpoints.state_dict_digest`,
    the weights alone, no paths) of A, the judge A, T, M's phase-1 end and each λ arm, and the table's digest
    (:func:`table_digest`). Two runs that print the same digests trained the same weights and scored the same table."""
    import json

    from violin_lightning.checkpoints import state_dict_digest

    ckpts = {"a": runs / "a" / "latest.ckpt", "judge_a": runs / "a" / "judge.ckpt", "t": runs / "t" / "latest.ckpt",
             "m_phase1_end": runs / "m" / "phase1-end.ckpt"}  # fmt: skip
    ckpts |= {f"m_{p.parent.parent.name}": p for p in sorted(table.parent.glob("lambda_ard_*/checkpoints/last.ckpt"))}
    out = {k: state_dict_digest(p) for k, p in ckpts.items() if p.exists()}
    out["table"] = table_digest(table.read_text())
    (runs / DIGESTS).write_text(json.dumps(out, indent=1) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", default="demo", help="experiment config for every stage (default: demo)")
    p.add_argument("--force", action="store_true", help="rerun stages whose outputs exist")
    p.add_argument("--only", nargs="+", choices=STAGES, help="run only these stages")
    p.add_argument("--runs-dir", default="runs", help="where runs and links go (default: runs)")
    a = p.parse_args(argv)

    overrides = [f"experiment={a.experiment}", f"paths.runs_dir={a.runs_dir}"]
    runs = Path(a.runs_dir)
    stages = a.only or list(STAGES)
    t0 = time.time()
    timings: dict[str, float] = {}
    table = None
    for stage in stages:
        t = time.time()
        print(f"[demo] {stage} ...", flush=True)
        if stage == "data":
            stage_data(overrides)
        elif stage == "train-a":
            if a.force or not (runs / "a" / "latest.ckpt").exists():
                run([_bin("violin-train-a"), *overrides])
        elif stage == "judge-a":
            if a.force or not (runs / "a" / "judge.ckpt").exists():
                run([_bin("violin-train-a"), *overrides, "seed=1", "link_name=judge", "test=false"])
        elif stage == "train-t":
            if a.force or not (runs / "t" / "latest.ckpt").exists():
                run([_bin("violin-train-t"), *overrides])
        elif stage == "ablate":
            sweep = ablate(overrides, "0,1.0", retrain=a.force)
            table = sweep / "table.md"
        elif stage == "report":
            if table is None:
                tables = sorted(runs.glob("m/ablate/*/table.md"))
                table = tables[-1] if tables else None
            if table is not None and table.exists():
                print(table.read_text())
                shutil.copyfile(table, runs / "demo_table.md")
                print(f"[demo] table: {table} (copied to {runs / 'demo_table.md'})")
                digests = write_digests(runs, table)
                print(f"[demo] digests ({runs / DIGESTS}): " + ", ".join(f"{k} {v[:16]}" for k, v in digests.items()))
            print(f"[demo] TensorBoard logs: {runs}/  ->  make tensorboard")
        timings[stage] = time.time() - t
        print(f"[demo] {stage} done in {timings[stage]:.0f} s", flush=True)
    print(f"[demo] total {time.time() - t0:.0f} s: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
