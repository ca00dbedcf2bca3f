"""Kill M's training with SIGKILL before and after the phase boundary, resume each time from
``last.ckpt``, and compare phase, λ_ARD and the loss trajectory with an uninterrupted run.

    python scripts/resume_check.py [--steps 60 --switch 30 --kill 20 45] [hydra overrides]

Both runs use the same config (default: the demo experiment, shortened). The per-step values are
read back from TensorBoard; the script prints a table and exits non-zero on any difference.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

TAGS = ("train/loss", "train/loss_pose", "train/loss_ard", "train/lambda_ard", "train/phase")


def scalars(run: Path) -> dict[str, dict[int, float]]:
    out: dict[str, dict[int, float]] = {}
    for f in sorted(run.rglob("events.out.tfevents*")):
        ea = EventAccumulator(str(f), size_guidance={"scalars": 0})
        ea.Reload()
        for tag in ea.Tags()["scalars"]:
            if tag in TAGS:
                out.setdefault(tag, {}).update({e.step: e.value for e in ea.Scalars(tag)})
    return out


def launch(run: Path, args: list[str], ckpt: Path | None = None) -> subprocess.Popen:
    exe = Path(sys.executable).parent / "violin-train-m"
    cmd = [str(exe), *args, f"hydra.run.dir={run}", "link_name=null"]
    if ckpt is not None:
        cmd.append(f"ckpt_path={ckpt}")
    print("+", " ".join(cmd), flush=True)
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def last_step(run: Path) -> int:
    steps = [int(p.stem.removeprefix("step")) for p in (run / "checkpoints").glob("step*.ckpt")]
    return max(steps, default=-1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--switch", type=int, default=30)
    p.add_argument("--every", type=int, default=5, help="checkpoint every N steps")
    p.add_argument("--kill", type=int, nargs="+", default=[20, 45],
                   help="SIGKILL once a checkpoint at or past each step exists")
    p.add_argument("--out", type=Path, default=Path("runs/resume_check"))
    p.add_argument("overrides", nargs="*", default=["experiment=demo"])
    a = p.parse_args(argv)
    args = [*a.overrides, f"trainer.max_steps={a.steps}", f"callbacks.two_phase.switch_step={a.switch}",
            f"callbacks.model_checkpoint.every_n_train_steps={a.every}", "trainer.val_check_interval=100000",
            "trainer.log_every_n_steps=1", "callbacks.two_phase.link=null",
            "callbacks.progress_bar.refresh_rate=0"]  # fmt: skip
    ref, cut = a.out / "uninterrupted", a.out / "interrupted"
    for d in (ref, cut):
        if d.exists():
            raise SystemExit(f"{d} exists; remove it or pass --out")
    t0 = time.time()
    if launch(ref, args).wait() != 0:
        raise SystemExit("the uninterrupted run failed")
    ckpt = None
    for k in a.kill:
        proc = launch(cut, args, ckpt)
        while proc.poll() is None and last_step(cut) < k:
            time.sleep(0.2)
        if proc.poll() is not None:
            raise SystemExit(f"the run ended before step {k}")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        ckpt = cut / "checkpoints" / "last.ckpt"
        print(f"SIGKILL after the checkpoint at step {last_step(cut)}; resuming from {ckpt}", flush=True)
    if launch(cut, args, ckpt).wait() != 0:
        raise SystemExit("the resumed run failed")
    r, c = scalars(ref), scalars(cut)
    bad = 0
    print(f"{'step':>5} {'phase':>5} {'lambda':>7} {'loss (uninterrupted)':>22} {'loss (killed+resumed)':>22}")
    for step in sorted(r.get("train/loss", {})):
        vals = [(tag, r.get(tag, {}).get(step), c.get(tag, {}).get(step)) for tag in TAGS]
        diff = [tag for tag, x, y in vals if x is not None and x != y]
        bad += bool(diff)
        print(f"{step:5d} {r['train/phase'].get(step, float('nan')):5.0f} "
              f"{r['train/lambda_ard'].get(step, float('nan')):7.2f} "
              f"{r['train/loss'][step]:22.9f} {c.get('train/loss', {}).get(step, float('nan')):22.9f}"
              + (f"   DIFFERS: {diff}" if diff else ""))  # fmt: skip
    print(f"{bad} of {len(r.get('train/loss', {}))} logged steps differ; {time.time() - t0:.0f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
