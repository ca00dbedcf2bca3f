"""``violin-prepare``: prepare the memory-mapped feature cache of a dataset
(:func:`violin_lightning.data.cache.prepare`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from violin_lightning.data.cache import DEFAULT_FEATURES, DEFAULT_SPLIT, prepare
from violin_lightning.errors import PrepareError


def main(argv: list[str] | None = None) -> int:
    """``violin-prepare``: prepare the feature cache of a dataset."""
    ap = argparse.ArgumentParser(prog="violin-prepare",
                                 description="Prepare the memory-mapped feature cache of a dataset of takes.")
    ap.add_argument("--data-dir", required=True, help="directory holding take directories")
    ap.add_argument("--cache-dir", default=None, help="cache directory (default: <data-dir>/.cache)")
    ap.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    ap.add_argument("--fps", type=int, default=DEFAULT_FEATURES["fps"], help="motion frame rate the takes must have")
    ap.add_argument("--sample-rate", type=int, default=DEFAULT_FEATURES["sample_rate"],
                    help="audio rate for mel features (multiple of fps)")
    ap.add_argument("--n-mels", type=int, default=DEFAULT_FEATURES["n_mels"])
    ap.add_argument("--n-fft", type=int, default=None, help="STFT size (default: power of two >= 4 hops)")
    ap.add_argument("--fmin", type=float, default=DEFAULT_FEATURES["fmin"], help="lowest mel frequency (Hz)")
    ap.add_argument("--fmax", type=float, default=None, help="highest mel frequency (Hz, default sample_rate/2)")
    ap.add_argument("--pitch-min", type=int, default=DEFAULT_FEATURES["pitch_min"])
    ap.add_argument("--pitch-max", type=int, default=DEFAULT_FEATURES["pitch_max"])
    ap.add_argument("--max-gap-frames", type=int, default=DEFAULT_FEATURES["max_gap_frames"],
                    help="longest NaN run that is interpolated")
    ap.add_argument("--val-fraction", type=float, default=DEFAULT_SPLIT["val_fraction"])
    ap.add_argument("--test-fraction", type=float, default=DEFAULT_SPLIT["test_fraction"])
    ap.add_argument("--split-file", default=None, help='JSON {"train": [pieces], "val": [...], "test": [...]}')
    ap.add_argument("--seed", type=int, default=0, help="split seed")
    ap.add_argument("--on-error", choices=("raise", "skip"), default="raise",
                    help="a bad take stops (raise) or is left out (skip)")
    ap.add_argument("--prune", action="store_true", help="remove cache entries no manifest refers to")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    from violin_lightning.errors import InputError
    from violin_lightning.validate import check_prepare

    try:
        check_prepare(a)
    except InputError as e:
        print(f"violin-prepare: error: {e}", file=sys.stderr)
        return 2
    cache_dir = a.cache_dir or str(Path(a.data_dir) / ".cache")
    fcfg = {
        "fps": a.fps, "sample_rate": a.sample_rate, "n_mels": a.n_mels, "n_fft": a.n_fft, "fmin": a.fmin,
        "fmax": a.fmax,
        "pitch_min": a.pitch_min, "pitch_max": a.pitch_max, "max_gap_frames": a.max_gap_frames,
    }  # fmt: skip
    scfg = {"val_fraction": a.val_fraction, "test_fraction": a.test_fraction, "seed": a.seed,
            "split_file": a.split_file}
    try:
        prepare(a.data_dir, cache_dir, fcfg, workers=a.workers, split=scfg, on_error=a.on_error,
                progress=not a.no_progress, prune=a.prune)
    except (PrepareError, ValueError) as e:
        print(f"violin-prepare: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

