"""``make bench``: run every ``benchmarks/bench_*.py`` in turn, one at a time, and keep their output.

Benchmarks run sequentially because two of them at once would share the 2 cores and measure
each other. Each one records how much CPU other processes used while it ran and repeats a
measurement when that share is high. Output goes to the terminal and to ``bench_results/``.

Usage: ``python -m benchmarks.run [NAME ...]`` (names without ``bench_``; default: all).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: Arguments for benchmarks that need an input; a benchmark whose input is missing is skipped.
DEFAULT_ARGS = {"bench_generate": ["--ckpt", "runs/m/latest.ckpt", "--a-ckpt", "runs/a/latest.ckpt"]}
NEEDS = {"bench_generate": ["runs/m/latest.ckpt"],
         "bench_shared_cores": ["runs/m/latest.ckpt", "runs/t/latest.ckpt"]}


def main(argv: list[str] | None = None) -> int:
    names = list(argv if argv is not None else sys.argv[1:])
    scripts = sorted(HERE.glob("bench_*.py"))
    if names:
        scripts = [s for s in scripts if s.stem.removeprefix("bench_") in names]
        if not scripts:
            print(f"no benchmark named {names}; have: "
                  f"{[s.stem.removeprefix('bench_') for s in sorted(HERE.glob('bench_*.py'))]}")
            return 2
    out_dir = HERE.parent / "bench_results"
    out_dir.mkdir(exist_ok=True)
    failed = []
    for script in scripts:
        print(f"=== {script.stem} ===", flush=True)
        missing = [p for p in NEEDS.get(script.stem, []) if not (HERE.parent / p).exists()]
        if missing:
            print(f"=== {script.stem}: skipped, it needs {missing} (run `make demo` or `make train-m` first) ===\n")
            continue
        t = time.time()
        proc = subprocess.run([sys.executable, "-m", f"benchmarks.{script.stem}", *DEFAULT_ARGS.get(script.stem, [])],
                              cwd=HERE.parent,
                              capture_output=True, text=True)  # fmt: skip
        text = proc.stdout + (f"\n[stderr]\n{proc.stderr[-4000:]}" if proc.returncode else "")
        print(text, flush=True)
        (out_dir / f"{script.stem}.txt").write_text(text)
        print(f"=== {script.stem}: {'ok' if proc.returncode == 0 else 'FAILED'} in {time.time() - t:.0f} s ===\n")
        if proc.returncode:
            failed.append(script.stem)
    if failed:
        print(f"failed: {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
