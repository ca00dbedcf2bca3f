"""DTW speed: 64 pairs of 480 × 480 frames × 231 dims (the model tensor's 77 rows × 3).

Compares, on the same pairs and in one run:

* our numba backend (fused L1 cost + DP, all cores, and on 1 thread for a per-core figure);
* dtaidistance's C DTW (``dtw_ndim.distance(use_c=True)`` per pair). It only knows a Euclidean
  frame cost, so it is a speed yardstick, not a reference for values;
* our torch wavefront backend on CPU, and on CUDA when a GPU is present.

Every timing records the CPU share that other processes used while it ran and is repeated when
that share is high (``benchmarks.common.measure``). Numbers on a shared machine are noisy.

Usage: ``python -m benchmarks.bench_metrics [--pairs 64 --frames 480 --dims 231]``.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
import torch

from benchmarks.common import Timing, fmt_share, measure
from violin_lightning.metrics.dtw import dtw_numba, dtw_torch


def _pairs(n: int, frames: int, dims: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random-walk trajectories (metres), like motion; a target that is a warped, noisy copy."""
    rng = np.random.default_rng(seed)
    a = np.cumsum(rng.normal(scale=0.002, size=(n, frames, dims)), axis=1).astype(np.float32)
    b = np.roll(a, 3, axis=1) + rng.normal(scale=0.005, size=a.shape).astype(np.float32)
    return a, b


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=64)
    ap.add_argument("--frames", type=int, default=480)
    ap.add_argument("--dims", type=int, default=231)
    ap.add_argument("--tries", type=int, default=3, help="repeats while other processes use too much CPU")
    ap.add_argument("--max-other-share", type=float, default=0.15, help="repeat a timing above this share")
    ap.add_argument("--no-torch-cpu", action="store_true", help="skip the torch wavefront on CPU")
    args = ap.parse_args(argv)

    from dtaidistance import dtw_ndim

    a32, b32 = _pairs(args.pairs, args.frames, args.dims)
    a64, b64 = a32.astype(np.float64), b32.astype(np.float64)  # dtaidistance's C code works in double
    print(f"DTW, {args.pairs} pairs of {args.frames} x {args.frames} frames x {args.dims} dims; "
          f"{numba.get_num_threads()} numba threads, {torch.get_num_threads()} torch threads")  # fmt: skip

    t0 = time.perf_counter()
    dtw_numba(a32[:1, :8], b32[:1, :8])  # compile or load the cached kernel
    print(f"numba kernel compile/load: {time.perf_counter() - t0:.2f} s")

    results: list[tuple[str, Timing]] = []
    vals: dict[str, np.ndarray] = {}

    def run_numba():
        vals["numba"] = dtw_numba(a32, b32)

    results.append(
        (
            f"ours, numba ({numba.get_num_threads()} threads)",
            measure(run_numba, args.max_other_share, args.tries),
        )
    )
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    results.append(("ours, numba (1 thread)", measure(run_numba, args.max_other_share, args.tries)))
    numba.set_num_threads(threads)

    def run_dtai():
        vals["dtai"] = np.array([dtw_ndim.distance(a64[i], b64[i], use_c=True) for i in range(args.pairs)])

    dtai = measure(run_dtai, args.max_other_share, args.tries)
    results.append(("dtaidistance C, Euclidean (1 thread)", dtai))

    if not args.no_torch_cpu:
        ta, tb = torch.from_numpy(a32), torch.from_numpy(b32)

        def run_torch_cpu():
            vals["torch"] = dtw_torch(ta, tb).numpy()

        results.append(
            (
                f"ours, torch wavefront CPU ({torch.get_num_threads()} threads)",
                measure(run_torch_cpu, args.max_other_share, 1),
            )
        )
    if torch.cuda.is_available():
        ca, cb = torch.from_numpy(a32).cuda(), torch.from_numpy(b32).cuda()
        dtw_torch(ca[:2], cb[:2])
        torch.cuda.synchronize()

        def run_cuda():
            vals["cuda"] = dtw_torch(ca, cb).cpu().numpy()
            torch.cuda.synchronize()

        results.append(
            (f"ours, torch wavefront CUDA ({torch.cuda.get_device_name()})", measure(run_cuda, 1.0, 1))
        )

    print()
    print("| backend | seconds | vs dtaidistance | other processes' CPU |")
    print("|---|---|---|---|")
    for name, t in results:
        print(f"| {name} | {t.seconds:.3f} | {dtai.seconds / t.seconds:.1f}x | {fmt_share(t)} |")
    print()
    for k in ("torch", "cuda"):
        if k in vals:
            print(f"max |numba - {k}| = {np.max(np.abs(vals['numba'] - vals[k])):.2e} (same L1 definition)")
    print(f"speed-up of the numba backend over dtaidistance's C DTW: {dtai.seconds / results[0][1].seconds:.1f}x "
          "(target >= 10x; timings are noisy on a shared machine)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
