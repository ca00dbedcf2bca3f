"""``violin-generate`` on shared cores: idle, and beside one busy single-threaded process.

The protocol (frozen): a synthetic piece of 60 s (``bench_generate.make_piece`` at M's fps and sample
rate), ``violin-generate`` with its defaults (``conf/generate.yaml``: T's guide, DDIM-50,
autoregressive) and ``video=false``, run as the console script in a fresh process, so that the
thread settings it starts with are the ones a user gets; the median wall time of 3 runs, first on
idle cores, then with one busy single-threaded process (a Python busy loop at the same niceness,
nice 0 from a plain shell) running beside it for the whole run. Target: the competing median at most
2x the idle one.

Each run records the CPU share that processes other than ``violin-generate`` and the competitor used
(system-wide busy time minus the two processes' own, over the wall time and the number of cores); a
run over ``--max-other-share`` is repeated (up to 3 tries, the least disturbed kept).

Usage: ``python -m benchmarks.bench_shared_cores [--ckpt runs/m/latest.ckpt --t-ckpt runs/t/latest.ckpt
--seconds 60 --runs 3 --json out.json]``. Environment variables such as ``OMP_WAIT_POLICY`` and
``OMP_NUM_THREADS`` pass through to ``violin-generate`` (docs/benchmarks.md, "Shared cores").
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

from benchmarks.common import _busy

BIN = Path(sys.executable).parent
BUSY_LOOP = "while True:\n    pass\n"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu(proc: psutil.Process | None) -> float:
    if proc is None:
        return 0.0
    t = proc.cpu_times()
    return t.user + t.system


def one_run(cmd: list[str], out: Path, competitor: psutil.Process | None, cwd: Path) -> dict:
    """Run ``cmd`` once (``out`` removed first); its wall time and the other processes' CPU share."""
    shutil.rmtree(out, ignore_errors=True)
    n = psutil.cpu_count() or 1
    sys0, kids0, comp0, t0 = _busy(psutil.cpu_times()), _children_cpu(), _cpu(competitor), time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    sys1, kids1, comp1 = _busy(psutil.cpu_times()), _children_cpu(), _cpu(competitor)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    mine, theirs = kids1 - kids0, comp1 - comp0
    other = max(0.0, (sys1 - sys0) - mine - theirs) / (dt * n)
    return {"seconds": dt, "cpu_s": mine, "competitor_cpu_share": theirs / (dt * n), "other_cpu_share": other}


def timed(cmd: list[str], out: Path, competitor: psutil.Process | None, cwd: Path, max_other: float,
          tries: int = 3) -> dict:  # fmt: skip
    """:func:`one_run`, repeated while other processes used more than ``max_other`` of the cores."""
    best = None
    for i in range(1, tries + 1):
        r = one_run(cmd, out, competitor, cwd)
        r["tries"] = i
        if best is None or r["other_cpu_share"] < best["other_cpu_share"]:
            best = r
        if r["other_cpu_share"] <= max_other:
            break
    best["tries"] = i
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", default="runs/m/latest.ckpt", help="M checkpoint (generate.yaml's default)")
    ap.add_argument("--t-ckpt", default="runs/t/latest.ckpt", help="T checkpoint (generate.yaml's default)")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--max-other-share", type=float, default=0.15)
    ap.add_argument("--out", default=None, help="keep the outputs here (default: a temporary folder)")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    args = ap.parse_args(argv)

    from benchmarks.bench_generate import make_piece
    from violin_lightning import checkpoints

    cwd = Path.cwd()
    ckpt, t_ckpt = Path(args.ckpt).absolute(), Path(args.t_ckpt).absolute()
    spec = checkpoints.data_spec(checkpoints.load_m(ckpt))
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_shared_cores-"))
    root.mkdir(parents=True, exist_ok=True)
    wav = make_piece(root / "piece.wav", args.seconds, int(spec.fps), int(spec.features["sample_rate"]))
    out = root / "generated"
    cmd = [str(BIN / "violin-generate"), f"audio={wav}", f"ckpt={ckpt}", f"t_ckpt={t_ckpt}", f"out={out}",
           "video=false", f"hydra.run.dir={root / 'hydra'}"]  # fmt: skip
    env = {k: os.environ[k] for k in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "VIOLIN_THREADS") if k in os.environ}
    runs_of = {p: p.resolve().parent.parent.name for p in (ckpt, t_ckpt)}  # <run>/checkpoints/last.ckpt
    print(f"violin-generate on {args.seconds:.0f} s of audio ({spec.fps:g} fps), defaults, video=false; "
          f"M {ckpt} (run {runs_of[ckpt]}), T {t_ckpt} (run {runs_of[t_ckpt]}); {psutil.cpu_count()} cores; "
          f"environment: {env or 'nothing set'}", flush=True)
    results: dict = {"env": env, "ckpt": str(ckpt), "t_ckpt": str(t_ckpt), "seconds": args.seconds}
    for label in ("idle", "competing"):
        competitor = None
        if label == "competing":
            comp = subprocess.Popen([sys.executable, "-c", BUSY_LOOP])
            competitor = psutil.Process(comp.pid)
            time.sleep(1.0)
        try:
            runs = [timed(cmd, out, competitor, cwd, args.max_other_share) for _ in range(args.runs)]
        finally:
            if competitor is not None:
                comp.kill()
                comp.wait()
        med = statistics.median(r["seconds"] for r in runs)
        results[label] = {"median_s": med, "runs": runs}
        for r in runs:
            print(f"  {label:>9}: {r['seconds']:6.1f} s wall, {r['cpu_s']:6.1f} s CPU; competitor "
                  f"{100 * r['competitor_cpu_share']:.0f}% of the cores, others "
                  f"{100 * r['other_cpu_share']:.0f}% ({r['tries']} tr{'y' if r['tries'] == 1 else 'ies'})", flush=True)
        print(f"{label}: median {med:.1f} s of {args.runs}", flush=True)
    ratio = results["competing"]["median_s"] / results["idle"]["median_s"]
    results["ratio"] = ratio
    print(f"competing / idle: {ratio:.2f}x (target <= 2x): {'met' if ratio <= 2.0 else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    if not args.out:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
