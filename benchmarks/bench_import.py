"""Importer: speed of ``violin-import`` on a 10-minute recording, the round trip of 2-minute
synthetic takes through markers (1 mm noise, gaps on 10 % of the markers) and back, and the
recovery of planted clock offsets (2-minute takes) and drift (the 10-minute take).

Speed target: >= 50x real time on 2 cores (C3D and TRC, the shipped map, the static trial, the
clocks aligned: the C3D by its timecode, the TRC by correlation). Round trip: joint error where no
marker was missing, violin and bow pose errors, the oracle's note F1 of the imported motion against
the original's.

Usage: ``python -m benchmarks.bench_import [--minutes 10] [--takes 3] [--take-minutes 2]``
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import fmt_share, measure  # noqa: E402
from violin_lightning.data.importers import synthetic_markers as sm  # noqa: E402
from violin_lightning.data.importers.marker_map import MarkerMap  # noqa: E402
from violin_lightning.data.importers.recording import ImportOptions, import_recording  # noqa: E402
from violin_lightning.data.importers.roundtrip import compare, format_comparison, joint_valid_mask  # noqa: E402
from violin_lightning.data.score.melody import generate_melody  # noqa: E402
from violin_lightning.data.synthetic import synthesize_take  # noqa: E402
from violin_lightning.data.take import Take  # noqa: E402


def speed(minutes: float, work: Path) -> None:
    t0 = time.perf_counter()
    take = synthesize_take(generate_melody(900, minutes * 60.0, name="long"), 1, 900, fps=60)
    paths, deg = sm.write_recording(take, work / "rec", formats=("c3d", "trc"), noise_mm=1.0, seed=9)
    print(f"setup: a {take.duration:.1f} s take ({take.n_frames} frames, {len(sm.marker_labels())} markers) "
          f"synthesised and written in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    res: dict = {}
    for fmt in ("c3d", "trc"):
        opts = ImportOptions(overwrite=True, name=f"long_{fmt}", up="+y" if fmt == "trc" else None)
        tm = measure(lambda fmt=fmt, opts=opts: res.update({fmt: import_recording(paths[fmt], work / "out", opts)}))
        print(f"import {fmt.upper()}: {tm.seconds:.2f} s for {take.duration:.0f} s of recording = "
              f"**{take.duration / tm.seconds:.0f}x real time** ({fmt_share(tm)}); target >= 50x")  # fmt: skip
    imp = Take.load(res["c3d"].take_dir)
    labels = sm.marker_labels()
    valid = joint_valid_mask(MarkerMap.load(), labels, deg.missing_mask(labels, take.n_frames))
    print(f"round trip of the {minutes:g}-minute take:\n  " + format_comparison(compare(take, imp,
            valid)).replace("\n", "\n  "))


def roundtrips(n: int, minutes: float, work: Path) -> None:
    mmap = MarkerMap.load()
    labels = sm.marker_labels()
    rows = []
    for k in range(n):
        performer = (2 * k) % 6
        take = synthesize_take(generate_melody(500 + k, minutes * 60.0, name=f"rt{k}"), performer, 500 + k, fps=60)
        paths, deg = sm.write_recording(take, work / f"rt{k}", noise_mm=1.0, seed=100 + k)
        res = import_recording(paths["c3d"], work / "rt_out", ImportOptions(overwrite=True))
        imp = Take.load(res.take_dir)
        c = compare(take, imp, joint_valid_mask(mmap, labels, deg.missing_mask(labels, take.n_frames)))
        g = res.report["take_gaps"]
        print(f"take {k} (performer p{performer}, {take.duration:.1f} s, {len(deg.occluded)} occluded markers, "
              f"{100 * g['fraction']:.1f}% gap frames, {g['masked_frames']} masked):\n  "
              + format_comparison(c).replace("\n", "\n  "))  # fmt: skip
        rows.append(c)

    def col(f):
        return np.array([f(c) for c in rows])

    print("\nround trip, mean over takes (worst take in brackets); targets in the last column:")
    for name, f, target, worst in (
        ("joints, mm (no marker missing)", lambda c: c["joints_mm"]["mean"], "< 2", max),
        ("violin rotation, deg", lambda c: c["violin"]["rotation_deg"]["mean"], "< 0.5", max),
        ("violin translation, mm", lambda c: c["violin"]["translation_mm"]["mean"], "< 1", max),
        ("bow translation, mm", lambda c: c["bow"]["translation_mm"]["mean"], "< 1", max),
        ("bow rotation about the stick, deg", lambda c: c["bow"]["about_stick_deg"]["mean"], "< 1", max),
        ("bow rotation about y, deg", lambda c: c["bow"]["about_y_deg"]["mean"], "< 0.5", max),
        ("bow rotation about z, deg", lambda c: c["bow"]["about_z_deg"]["mean"], "< 0.5", max),
        ("note F1 original - imported", lambda c: c["note_f1"]["difference"], "<= 0.03", max),
    ):
        v = col(f)
        print(f"  {name:36s} {v.mean():.4f} ({worst(v):.4f})   {target}")


def alignment(n: int, minutes: float, drift_minutes: float, work: Path) -> None:
    """Planted clocks: offsets of up to ±2 s on 2-minute takes (correlation, no sync event), and a
    0.1 % drift of the MIDI's and the mocap's clocks on a 10-minute take."""
    rng = np.random.default_rng(31)
    errs = {"mocap": [], "midi": []}
    for k in range(n):
        take = synthesize_take(generate_melody(600 + k, minutes * 60.0, name=f"al{k}"), k % 6, 600 + k, fps=60)
        ck = sm.Clocks(audio_lead_s=2.5, audio_tail_s=2.5, mocap_offset_s=float(rng.uniform(-2, 2)),
                       midi_offset_s=float(rng.uniform(-2, 2)), timecode=False)  # fmt: skip
        paths, _ = sm.write_recording(take, work / f"al{k}", clocks=ck, seed=k)
        al = import_recording(paths["c3d"], work / "al_out", ImportOptions(overwrite=True)).report["alignment"]
        for clock, planted in (("mocap", ck.mocap_offset_s), ("midi", ck.midi_offset_s)):
            errs[clock].append(1e3 * (al[clock]["offset_s"] - planted))
        print(f"take {k}: mocap planted {ck.mocap_offset_s:+.4f} s, error {errs['mocap'][-1]:+.1f} ms; "
              f"midi planted {ck.midi_offset_s:+.4f} s, error {errs['midi'][-1]:+.1f} ms")  # fmt: skip
    for clock, e in errs.items():
        e = np.abs(e)
        print(f"{clock} offset error over {n} takes: mean {e.mean():.1f} ms, max {e.max():.1f} ms (one frame: 16.7 ms)")
    take = synthesize_take(generate_melody(990, drift_minutes * 60.0, name="drift"), 3, 990, fps=60)
    ck = sm.Clocks(audio_lead_s=2.5, audio_tail_s=2.5, mocap_offset_s=0.8, mocap_drift=1e-3, midi_offset_s=-1.3,
                   midi_drift=-1e-3, timecode=False)  # fmt: skip
    paths, _ = sm.write_recording(take, work / "drift", clocks=ck, seed=7)
    al = import_recording(paths["c3d"], work / "al_out", ImportOptions(overwrite=True)).report["alignment"]
    for clock, planted in (("mocap", ck.mocap_drift), ("midi", ck.midi_drift)):
        got = al[clock]["drift_ppm"]
        offset = ck.mocap_offset_s if clock == "mocap" else ck.midi_offset_s
        print(f"drift, {take.duration:.0f} s take, {clock}: planted {planted * 1e6:+.0f} ppm, recovered {got:+.1f} ppm "
              f"({100 * abs(got * 1e-6 - planted) / abs(planted):.1f}% off; target < 20%); offset error "
              f"{1e3 * (al[clock]['offset_s'] - offset):+.1f} ms")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the speed recording (default 10)")
    ap.add_argument("--takes", type=int, default=3, help="round-trip takes (default 3)")
    ap.add_argument("--take-minutes", type=float, default=2.0, help="length of each round-trip take (default 2)")
    ap.add_argument("--align-takes", type=int, default=6, help="takes with planted offsets (default 6)")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench_import_"))
    try:
        speed(args.minutes, work)
        roundtrips(args.takes, args.take_minutes, work)
        print()
        alignment(args.align_takes, args.take_minutes, args.minutes, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
