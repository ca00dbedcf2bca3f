"""Long-form generation on the CPU: wall time, real-time factor and seams for a synthetic piece.

Synthesises a piece (``score.melody.generate_melody`` performed by ``synthetic.synthesize_take``, NumPy
violin audio) of ``--seconds`` at M's fps, writes its audio to a WAV, and runs
:func:`violin_lightning.commands.generate.generate` for each mode (autoregressive, inpaint) and each DDIM step
count (default 50 and 10). Reports per run: sampling seconds and RTF (sampling time / audio time),
end-to-end seconds and RTF (load, features, sampling, npz/BVH export and round trip, replay; the
preview video only where ``--video``), the raw seam jerk ratio (jerk of third differences crossing a
window junction / jerk inside windows, no smoothing; target <= 1.5), the optional post-filter's
ratio, and the BVH round-trip error (mm, bvhio). Timings record the CPU share other processes used
(``benchmarks.common``); on a shared machine they are noisy.

Usage: ``python -m benchmarks.bench_generate --ckpt runs/m/latest.ckpt [--seconds 60 --steps 50 10
--video --a-ckpt runs/a/latest.ckpt --out runs/bench_generate]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf

from benchmarks.common import fmt_share, measure


def make_piece(path: Path, seconds: float, fps: int, sample_rate: int, seed: int = 0) -> Path:
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take

    take = synthesize_take(generate_melody(seed, duration_s=seconds), performer=0, seed=seed, fps=fps,
                           sample_rate=sample_rate)  # fmt: skip
    sf.write(str(path), np.asarray(take.audio, dtype=np.float32), take.sample_rate)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True, help="M checkpoint")
    ap.add_argument("--a-ckpt", default=None, help="A checkpoint for replay.wav (default: the one M recorded)")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--steps", type=int, nargs="+", default=[50, 10])
    ap.add_argument("--modes", nargs="+", default=["autoregressive", "inpaint"])
    ap.add_argument("--overlap", type=float, default=0.25)
    ap.add_argument("--video", action="store_true", help="also render preview.mp4 (first run only)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None, help="keep the outputs here (default: a temporary folder)")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    args = ap.parse_args(argv)

    from violin_lightning import checkpoints
    from violin_lightning.commands.generate import generate

    spec = checkpoints.data_spec(checkpoints.load_m(args.ckpt))
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_generate-"))
    root.mkdir(parents=True, exist_ok=True)
    wav = make_piece(root / "piece.wav", args.seconds, int(spec.fps), int(spec.features["sample_rate"]))
    print(f"piece: {args.seconds:.0f} s at {spec.fps:g} fps, M windows of {spec.window} frames ({spec.source})")
    rows = []
    first = True
    for mode in args.modes:
        for steps in args.steps:
            out = root / f"{mode}-ddim{steps}"
            shutil.rmtree(out, ignore_errors=True)
            res: dict = {}

            def run(out=out, mode=mode, steps=steps, video=args.video and first, res=res):
                shutil.rmtree(out, ignore_errors=True)
                res.update(generate(wav, args.ckpt, out, steps=steps, mode=mode, overlap=args.overlap,
                                    device=args.device, a_ckpt=args.a_ckpt, video=video, progress=False,
                                    postfilter=True))  # fmt: skip

            t = measure(run, tries=2)
            first = False
            row = {
                "mode": mode, "steps": steps, "sample_s": res["timings"]["sample"], "rtf": res["rtf"],
                "total_s": res["timings"]["total"], "rtf_total": res["rtf_total"],
                "preview_s": res["timings"].get("preview", 0.0), "windows": res["windows"], "rounds": res["rounds"],
                "seam_ratio": res["seams"]["ratio"], "blend_ratio": res["seams"]["blend_ratio"],
                "seam_ratio_postfilter": (res["seams_postfilter"] or {}).get("ratio"),
                "bvh_mean_mm": (res["bvh_error_mm"] or {}).get("mean_mm"),
                "bvh_p95_mm": (res["bvh_error_mm"] or {}).get("p95_mm"),
                "bone_var_mm": res["bvh_bone_variation_mm"]["mean_mm"], "contention": fmt_share(t),
            }  # fmt: skip
            rows.append(row)
            print(
                f"{mode:>14} DDIM-{steps:<3} windows {row['windows']:>3} rounds {row['rounds']:>3} | sampling "
                f"{row['sample_s']:7.1f} s RTF {row['rtf']:.3f} | total {row['total_s']:7.1f} s RTF "
                f"{row['rtf_total']:.3f} | seam ratio {row['seam_ratio']:.2f} (blend {row['blend_ratio']:.2f}, "
                f"post-filter {row['seam_ratio_postfilter'] or float('nan'):.2f}) | BVH {row['bvh_mean_mm']:.2f} mm "
                f"mean, p95 {row['bvh_p95_mm']:.2f} | {row['contention']}",
                flush=True,
            )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
