"""``make study``: what guided generation buys, with seeds, compute and every lever, outside ``make demo``.

Stages (each trains what it needs with ``violin-train-m``, skipping runs whose checkpoint exists, and
scores its rows with ``violin-evaluate`` on the test split; every table is written by the one table
writer, and ``study.json`` records the wall time of each stage):

1. seeds    the unguided M (the paper's, λ_ARD = 0) trained with 3 seeds at the demo's 1,800 steps; each
            scored unguided and with the default guide (T's transcription): mean ± std over seeds.
2. scaling  the same M at 1,800, 5,400 and 16,200 steps (seed 0): how much of the gain is the guide and
            how much is compute.
3. levers   every way M may follow the guide, at equal steps: constrained while sampling (the fingertips
            and bow, or both hands), the post-hoc snap, the guide as a condition (classifier-free, with a
            clean or a jittered training guide), the contact, smoothness, bone and foot losses in training
            (every arm of conf/levers/), and λ_ARD on top.

Usage: ``python -m violin_lightning.commands.study [--experiment demo] [--only seeds scaling levers]
[--runs-dir runs] [--steps 1800] [--scaling 1 3 9] [--jobs N] [hydra overrides]``; it needs A, the judge A and T (``make
demo`` trains them). Hydra overrides after the options go to every run, e.g. ``hydra/launcher=submitit_slurm`` to train
and score on a cluster (docs/cluster.md); every run is given absolute paths.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from omegaconf import OmegaConf

from violin_lightning.commands.ablate import default_guide, default_skeleton, hydra_job, run
from violin_lightning.launcher import pin_paths
from violin_lightning.models.guidance import guide_label

STAGES = ("seeds", "scaling", "levers")
SEEDS = (0, 1, 2)
SCALING = (1, 3, 9)  # multiples of the base steps: 1,800, 5,400 and 16,200 at the demo's sizes


def _m_job(name: str, root: Path, overrides: list[str], steps: int, extra: list[str]) -> list[str]:
    return hydra_job("violin-train-m",
                     [*overrides, f"trainer.max_steps={steps}", f"callbacks.two_phase.switch_step={steps}",
                                        "model.lambda_ard=0", "link_name=null", "callbacks.two_phase.link=null",
                                        *extra],
                     root / name)  # fmt: skip


def _trained_steps(ckpt: Path) -> int | None:
    """The training step a checkpoint was saved at (None: no checkpoint), read by the safe loader."""
    if not ckpt.exists():
        return None
    from violin_lightning.checkpoints import read_checkpoint

    return int(read_checkpoint(ckpt, "study checkpoint").get("global_step", 0))


def train_all(jobs: list[tuple[str, int, list[str]]], root: Path, overrides: list[str], n_jobs: int = 1) -> list[Path]:
    """Train the Ms ``jobs = [(name, steps, extra overrides)]`` into ``root/name``, up to ``n_jobs`` at once.

    A checkpoint that has its steps is reused; one short of them (a run stopped early leaves its periodic
    ``last.ckpt``) is resumed. With a cluster launcher each run is a job of its own; on one machine each
    gets an equal share of the cores as its torch threads (``OMP_NUM_THREADS``). Beside others a run
    writes its output to ``root/name.log``; a failed run raises naming its log, and the runs not yet
    started are not started. Returns the checkpoints, in order."""
    ckpts = [root / name / "checkpoints" / "last.ckpt" for name, _, _ in jobs]
    todo = []
    for (name, steps, extra), ckpt in zip(jobs, ckpts):
        done = _trained_steps(ckpt)
        if done is not None and done >= steps:
            print(f"[study] {name}: reusing {ckpt}", flush=True)
            continue
        if done is not None:  # a run stopped early leaves its periodic last.ckpt: go on from it
            print(f"[study] {name}: resuming {ckpt} at step {done} of {steps}", flush=True)
            extra = [*extra, f"ckpt_path={ckpt}"]
        todo.append((name, _m_job(name, root, overrides, steps, extra)))
    if n_jobs <= 1 or len(todo) <= 1:
        for _, cmd in todo:
            run(cmd)
        return ckpts
    env = os.environ | {"OMP_NUM_THREADS": str(max(1, (os.cpu_count() or 1) // min(n_jobs, len(todo))))}
    failed = threading.Event()

    def one(job: tuple[str, list[str]]) -> None:
        name, cmd = job
        if failed.is_set():  # another run failed: start no more
            print(f"[study] {name}: not started (another run failed)", flush=True)
            return
        log = root / f"{name}.log"
        print(f"[study] {name}: training (threads {env['OMP_NUM_THREADS']}; log {log})\n+ " + shlex.join(cmd),
              flush=True)
        t0 = time.time()
        with open(log, "w") as fh:
            rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env).returncode
        if rc:
            failed.set()
            raise RuntimeError(f"study: training {name} failed (exit {rc}); see {log}")
        print(f"[study] {name}: trained in {time.time() - t0:.0f} s", flush=True)

    with ThreadPoolExecutor(min(n_jobs, len(todo))) as pool:
        for f in [pool.submit(one, j) for j in todo]:
            f.result()
    return ckpts


def score(rows: dict, root: Path, name: str, overrides: list[str]) -> Path:
    """Score ``rows`` (``violin-evaluate`` arms) into ``root/name.md``; returns the CSV."""
    spec = root / f"{name}.arms.yaml"
    OmegaConf.save(OmegaConf.create(rows), spec)
    run(hydra_job("violin-evaluate", [*overrides, f"ckpt={spec}", f"out={root / name}"], root / (name + "_run")))
    return (root / name).with_suffix(".csv")


def _pair(ckpt: Path, tag: str) -> dict:
    guide = default_guide()
    return {tag: str(ckpt),
            f"{tag} + {guide_label(**guide)}": {"ckpt": str(ckpt), "guide": guide, "skeleton": default_skeleton()}}


def stage_seeds(root: Path, ov: list[str], steps: int, jobs: int = 1) -> None:
    ckpts = train_all([(f"m_seed{s}_{steps}", steps, [f"seed={s}"]) for s in SEEDS], root, ov, jobs)
    rows = {}
    for s, ckpt in zip(SEEDS, ckpts):
        rows |= _pair(ckpt, f"M seed {s}")
    csv = score(rows, root, "seeds", ov)
    write_spread(csv, root / "seeds_summary")


def write_spread(csv: Path, out: Path) -> None:
    """Mean ± std over the seeds of each arm (rows named ``M seed <s>`` and ``M seed <s> + ...``)."""
    import numpy as np

    from violin_lightning.commands.evaluate import COLUMNS, FLOAT_FORMAT
    from violin_lightning.metrics.table import read_table, write_table

    rows, protocol = read_table(csv)
    arms: dict[str, list[dict]] = {}
    for r in rows:
        if r["method"].startswith("M seed "):
            arm = re.sub(r"^M seed \d+", "M", r["method"])
            arms.setdefault(arm, []).append(r)
    out_rows = []
    for arm, rs in arms.items():
        for stat, fn in (("mean", np.mean), ("std", np.std)):
            row = {"method": f"{arm} ({stat} over {len(rs)} seeds)"}
            for c in COLUMNS[1:]:
                vals = [float(r[c]) for r in rs if r.get(c) not in (None, "")]
                row[c] = float(fn(vals)) if vals else None
            out_rows.append(row)
    write_table(out_rows, out, COLUMNS, protocol | {"training seeds": list(SEEDS)}, title="Seeds of M (mean and std)",
                float_format=FLOAT_FORMAT)  # fmt: skip


def stage_scaling(root: Path, ov: list[str], steps: int, jobs: int = 1, multiples: tuple[int, ...] = SCALING) -> None:
    # one at a time the shortest first (its row is ready soonest); with --jobs the longest first, so that
    # the shorter ones train beside it
    order = sorted(multiples, reverse=jobs > 1)
    ckpts = dict(zip(order, train_all([(f"m_seed0_{k * steps}", k * steps, []) for k in order], root, ov, jobs)))
    rows = {}
    for k in sorted(multiples):
        rows |= _pair(ckpts[k], f"M {k * steps} steps")
    score(rows, root, "scaling", ov)


def stage_levers(root: Path, ov: list[str], steps: int, runs: Path, jobs: int = 1) -> None:
    base, cond, jit, contact, smooth, bone, foot = train_all([
        (f"m_seed0_{steps}", steps, []),
        (f"m_cond_{steps}", steps, ["levers=guide_conditioning"]),
        (f"m_cond_jitter_{steps}", steps, ["levers=guide_jitter"]),
        (f"m_contact_{steps}", steps, ["levers=contact"]),
        (f"m_smoothness_{steps}", steps, ["levers=smoothness"]),
        (f"m_bone_{steps}", steps, ["levers=bone"]),
        (f"m_foot_{steps}", steps, ["levers=foot"]),
    ], root, ov, jobs)  # fmt: skip
    t = {"source": "t"}
    rows = {
        "M (unguided)": str(base),
        "M + guide (T, fingertips)": {"ckpt": str(base), "guide": t | {"mode": "constrain", "rows": "contact"}},
        "M + guide (T)": {"ckpt": str(base), "guide": t | {"mode": "constrain", "rows": "hands"}},
        "M + snap (T)": {"ckpt": str(base), "guide": t | {"mode": "snap"}},
        "M cond (no guide)": str(cond),
        "M cond + condition (T)": {"ckpt": str(cond), "guide": t | {"mode": "condition"}},
        "M cond + condition (T, w=2)": {"ckpt": str(cond), "guide": t | {"mode": "condition", "weight": 2.0}},
        "M cond + guide (T)": {"ckpt": str(cond), "guide": t | {"mode": "constrain"}},
        "M cond jitter + condition (T)": {"ckpt": str(jit), "guide": t | {"mode": "condition"}},
        "M contact loss (unguided)": str(contact),
        "M contact loss + guide (T)": {"ckpt": str(contact), "guide": t | {"mode": "constrain"}},
        "M smoothness losses (unguided)": str(smooth),
        "M smoothness losses + guide (T)": {"ckpt": str(smooth), "guide": t | {"mode": "constrain"}},
        "M bone loss (unguided)": str(bone),
        "M bone loss + guide (T)": {"ckpt": str(bone), "guide": t | {"mode": "constrain"}},
        "M foot loss (unguided)": str(foot),
        "M foot loss + guide (T)": {"ckpt": str(foot), "guide": t | {"mode": "constrain"}},
        "Mean pose + snap (T)": {"ckpt": "mean", "guide": t | {"mode": "snap"}},
    }
    lam1 = sorted(runs.glob("m/ablate/*/lambda_ard_1.0/checkpoints/last.ckpt"))
    if lam1:  # λ_ARD on top of the guide: the demo's λ = 1 arm (1,800 + 300 steps)
        rows["M λ_ARD=1 (demo) + guide (T)"] = {"ckpt": str(lam1[-1]), "guide": t | {"mode": "constrain"}}
    score(rows, root, "levers", ov)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", default="demo")
    p.add_argument("--only", nargs="+", choices=STAGES, help="run only these stages")
    p.add_argument("--runs-dir", default="runs", help="where A, the judge A and T are (default: runs)")
    p.add_argument("--steps", type=int, default=1800, help="M's training steps at equal compute (default 1800)")
    p.add_argument("--scaling", type=int, nargs="+", default=list(SCALING), metavar="K",
                   help="the scaling stage's training steps, as multiples of --steps (default 1 3 9)")
    p.add_argument("--jobs", type=lambda v: max(1, int(v)), default=1,
                   help="Ms of a stage trained at once, the cores shared out (default 1)")
    p.add_argument("overrides", nargs="*", help="Hydra overrides for every run, e.g. hydra/launcher=submitit_slurm")
    a = p.parse_intermixed_args(argv)  # options and Hydra overrides in any order
    runs = Path(a.runs_dir).absolute()
    root = runs / "study"
    root.mkdir(parents=True, exist_ok=True)
    ov = pin_paths([f"experiment={a.experiment}", f"paths.runs_dir={runs}", *a.overrides])
    for need in ("a/latest.ckpt", "a/judge.ckpt", "t/latest.ckpt"):
        if not (runs / need).exists():
            print(f"study: error: {runs / need} does not exist; run `make demo` first", file=sys.stderr)
            return 2
    timings: dict[str, float] = {}
    log = root / "study.json"
    for stage in a.only or STAGES:
        t0 = time.time()
        print(f"[study] {stage} ...", flush=True)
        {"seeds": lambda: stage_seeds(root, ov, a.steps, a.jobs),
         "scaling": lambda: stage_scaling(root, ov, a.steps, a.jobs, tuple(a.scaling)),
         "levers": lambda: stage_levers(root, ov, a.steps, runs, a.jobs)}[stage]()  # fmt: skip
        timings[stage] = time.time() - t0
        old = json.loads(log.read_text()) if log.exists() else {}
        log.write_text(json.dumps(old | {f"{stage}_seconds": timings[stage]}, indent=1))
        print(f"[study] {stage} done in {timings[stage]:.0f} s", flush=True)
    print("[study] " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + f"; tables in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
