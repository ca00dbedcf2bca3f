"""The synthetic violinist and its oracle: speed, ground-truth jerk, oracle scores, noise robustness.

    python benchmarks/bench_synthetic.py                 # speed, jerk, oracle F1, noise table
    python benchmarks/bench_synthetic.py --png docs/synthetic_take.png   # also the documentation figure

Speed: motion + audio generation of one take on one core (``torch``-free; BLAS threads pinned to 1),
as the real-time factor (take seconds per wall-clock second; median of ``--repeats``). Timings on a
shared machine are noisy.

Noise table: Gaussian noise of std 0, 2, 5, 10, 20, 40 mm on every coordinate of the model tensor
(all 77 rows, bow rotation rows included), decoded by :func:`violin_lightning.instrument.decode`:

* note F1: ``mir_eval.transcription.precision_recall_f1_overlap`` (onset 50 ms, pitch 50 cents,
  ``offset_ratio=None``) against the take's MIDI;
* onset F1: ``mir_eval.onset.f_measure`` (50 ms window) against the MIDI onsets;
* string accuracy: fraction of frames where the clean decode has contact whose string (and
  double-stop flag) the noisy decode reproduces;
* semitone error: mean |semitone_noisy − semitone_clean| (semitones) over frames where both have
  contact (frames without contact in the noisy decode count as 12 semitones);
* velocity r: Pearson correlation of the matched notes' velocities.

Each measure's halving level is the noise (log-interpolated) at which it falls to half its clean
value (for the semitone error: at which it reaches 0.5 semitone).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import mir_eval  # noqa: E402
import numpy as np  # noqa: E402

from violin_lightning import instrument as ins  # noqa: E402
from violin_lightning import skeleton as sk  # noqa: E402
from violin_lightning.data import synthetic as syn  # noqa: E402
from violin_lightning.data.score.melody import generate_melody  # noqa: E402

NOISE_MM = (0, 2, 5, 10, 20, 40)


def note_f1(ref: np.ndarray, est: np.ndarray) -> float:
    """Note F1 (onset 50 ms, pitch, no offsets) of notes arrays ``[N,4]`` (onset, offset, pitch, vel)."""
    if len(ref) == 0 or len(est) == 0:
        return float(len(ref) == len(est))
    return float(
        mir_eval.transcription.precision_recall_f1_overlap(
            ref[:, :2], mir_eval.util.midi_to_hz(ref[:, 2]), est[:, :2], mir_eval.util.midi_to_hz(est[:, 2]),
            onset_tolerance=0.05, offset_ratio=None,
        )[2]
    )  # fmt: skip


def onset_f1(ref: np.ndarray, est: np.ndarray) -> float:
    if len(ref) == 0 or len(est) == 0:
        return float(len(ref) == len(est))
    return float(mir_eval.onset.f_measure(np.unique(ref[:, 0]), np.unique(est[:, 0]), window=0.05)[0])


def velocity_r(ref: np.ndarray, est: np.ndarray) -> float:
    if len(ref) < 3 or len(est) < 3:
        return float("nan")
    m = mir_eval.transcription.match_notes(
        ref[:, :2], mir_eval.util.midi_to_hz(ref[:, 2]), est[:, :2], mir_eval.util.midi_to_hz(est[:, 2]),
        onset_tolerance=0.05, offset_ratio=None,
    )  # fmt: skip
    if len(m) < 3:
        return float("nan")
    a = np.array([ref[i, 3] for i, _ in m])
    b = np.array([est[j, 3] for _, j in m])
    return float(np.corrcoef(a, b)[0, 1])


def graded(clean: ins.OracleResult, noisy: ins.OracleResult) -> tuple[float, float]:
    """(string accuracy, semitone error) of a noisy decode against the clean decode."""
    c = clean.contact
    if not c.any():
        return float("nan"), float("nan")
    same = (noisy.string[c] == clean.string[c]) & (noisy.double_stop[c] == clean.double_stop[c])
    both = c & noisy.contact
    err = np.where(both, np.abs(noisy.semitone - clean.semitone), 12.0)[c]
    return float(same.mean()), float(np.nanmean(err))


def jerk(x: np.ndarray) -> float:
    """Paper eq. 11 with the project's reduction: mean over frames and coordinates of |Δ³x| (m)."""
    return float(np.abs(np.diff(x, 3, axis=0)).mean())


def halving(levels: list[float], values: list[float], target: float, rising: bool = False) -> str:
    """Noise level (mm, log-interpolated between measured levels) where ``values`` cross ``target``."""
    for (l0, v0), (l1, v1) in zip(zip(levels, values), zip(levels[1:], values[1:])):
        crossed = (v1 >= target) if rising else (v1 <= target)
        if crossed:
            if l0 == 0:
                return f"<= {l1:g}"
            f = (target - v0) / (v1 - v0) if v1 != v0 else 0.0
            return f"{np.exp(np.log(l0) + f * (np.log(l1) - np.log(l0))):.1f}"
    return f"> {levels[-1]:g}"


def speed(seconds: float, repeats: int) -> None:
    score = generate_melody(123, seconds)
    rates = []
    for r in range(repeats):
        t0 = time.perf_counter()
        take = syn.synthesize_take(score, r % 6, r, audio="numpy")
        dt = time.perf_counter() - t0
        rates.append(take.duration / dt)
    t0 = time.perf_counter()
    syn.synthesize_take(score, 0, 0, audio="silent")
    motion_only = take.duration / (time.perf_counter() - t0)
    print(f"speed: {take.duration:.1f} s take, motion + audio: real-time factor {np.median(rates):.0f}x "
          f"(median of {repeats}; min {min(rates):.0f}x); motion only {motion_only:.0f}x")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=12, help="generated melodies 0..N-1 (default 12)")
    ap.add_argument("--seconds", type=float, default=30.0, help="melody length (default 30 s)")
    ap.add_argument("--repeats", type=int, default=5, help="speed repeats (default 5)")
    ap.add_argument("--png", default=None, help="also write the documentation figure to this path")
    args = ap.parse_args(argv)

    speed(args.seconds, args.repeats)

    levels = list(NOISE_MM)
    table = {k: np.zeros((args.seeds, len(levels))) for k in ("note", "onset", "string", "semitone", "vel")}
    jerks, jerk_groups = [], {g: [] for g in ("body", "left_hand", "right_hand", "bow")}
    for seed in range(args.seeds):
        take = syn.synthesize_take(generate_melody(seed, args.seconds), seed % 6, seed, audio="silent")
        ref = take.score.as_array()
        x = take.model_tensor().astype(np.float64)
        jerks.append(jerk(x))
        for g in jerk_groups:
            jerk_groups[g].append(jerk(x[:, list(sk.GROUPS[g])]))
        clean = ins.decode(x, take.fps)
        rng = np.random.default_rng(1000 + seed)
        for i, mm in enumerate(levels):
            res = clean if mm == 0 else ins.decode(x + rng.normal(0.0, mm / 1000.0, x.shape), take.fps)
            table["note"][seed, i] = note_f1(ref, res.notes)
            table["onset"][seed, i] = onset_f1(ref, res.notes)
            table["string"][seed, i], table["semitone"][seed, i] = graded(clean, res)
            table["vel"][seed, i] = velocity_r(ref, res.notes)
    print(f"ground-truth jerk (mean |Δ³x| over frames and the 77x3 coordinates, 60 fps, m): "
          f"{np.mean(jerks):.6f} (paper GT: 0.000193); per group: "
          + ", ".join(f"{g} {np.mean(v):.6f}" for g, v in jerk_groups.items()))  # fmt: skip
    f1_gt = table["note"][:, 0]
    print(f"oracle note F1 on ground truth ({args.seeds} generated melodies of {args.seconds:.0f} s): "
          f"mean {f1_gt.mean():.4f}, min {f1_gt.min():.4f}")  # fmt: skip
    print()
    print("| noise std (mm) | " + " | ".join(f"{m:g}" for m in levels) + " | halves at (mm) |")
    print("|---" * (len(levels) + 2) + "|")
    names = {"note": "note F1", "onset": "onset F1", "string": "string accuracy vs clean",
             "semitone": "semitone error vs clean (st)", "vel": "velocity r (matched notes)"}  # fmt: skip
    for k, name in names.items():
        vals = list(np.nanmean(table[k], axis=0))
        if k == "semitone":
            half = halving(levels, vals, 0.5, rising=True)
        else:
            half = halving(levels, vals, 0.5 * vals[0])
        print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in vals) + f" | {half} |")

    if args.png:
        from violin_lightning import render

        take = syn.synthesize_take(generate_melody(3, 12.0), 1, 3, audio="silent")
        frames_t = (1.5, 4.0, 6.5)
        idx = [int(t * take.fps) for t in frames_t]
        render.render_frames(
            [(take.joints[f], take.bow[f], take.violin[f]) for f in idx], args.png,
            cameras=("side", "front", "player"), titles=[f"synthetic take p1, t = {t:.1f} s" for t in frames_t],
            panel_height=4.0, dpi=110,
        )  # fmt: skip
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
