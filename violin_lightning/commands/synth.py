"""``violin-synth``: write a dataset of synthetic takes (:func:`violin_lightning.data.synthetic.make_dataset`), or
re-render the audio of existing takes with FluidSynth (``--retimbre SRC``,
:func:`~violin_lightning.data.synthetic.dataset.retimbre_dataset`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from violin_lightning.data.synthetic.dataset import make_dataset, retimbre_dataset
from violin_lightning.data.synthetic.performance import AUDIO_BACKENDS


def build_parser() -> argparse.ArgumentParser:
    """``violin-synth``'s options."""
    ap = argparse.ArgumentParser(
        prog="violin-synth",
        description="Write a dataset of synthetic violin takes (motion, violin and bow poses, audio, MIDI): "
        "performers x pieces, seeded.",
    )
    ap.add_argument("out_dir", type=Path, help="folder to write the takes into")
    ap.add_argument("--performers", type=int, default=6, help="number of performers (default 6)")
    ap.add_argument("--pieces", type=int, default=12, help="number of pieces (default 12)")
    ap.add_argument(
        "--seconds", type=float, default=30.0, help="length of each piece in seconds (default 30)"
    )
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    ap.add_argument(
        "--source",
        default="melody",
        help="'melody' (generated), 'corpus' (music21 corpus) or a folder of MIDI files",
    )
    ap.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    ap.add_argument("--fps", type=int, default=60, help="motion frame rate (default 60)")
    ap.add_argument("--sample-rate", type=int, default=24000, help="audio sample rate (default 24000)")
    ap.add_argument("--audio", choices=AUDIO_BACKENDS, default="numpy", help="audio backend (default numpy)")
    ap.add_argument("--cache-dir", type=Path, default=None, help="cache of extracted corpus parts")
    ap.add_argument("--overwrite", action="store_true", help="replace takes that exist")
    ap.add_argument(
        "--markers", default=None,
        help="also write each take as a marker recording (c3d, trc or c3d,trc) into OUT_DIR/recordings, "
        "for violin-import (see docs/your_own_data.md)",
    )  # fmt: skip
    ap.add_argument("--marker-noise-mm", type=float, default=1.0, help="RMS 3-D marker noise (default 1 mm)")
    ap.add_argument(
        "--occluded", type=float, default=0.1, help="fraction of markers with occlusion gaps (default 0.1)"
    )
    ap.add_argument("--retimbre", type=Path, default=None, metavar="SRC",
                    help="instead of synthesising, copy the takes of SRC into OUT_DIR with their audio rendered by "
                    "FluidSynth from their MIDI (the same motion, another timbre); needs fluidsynth and a GM soundfont")
    ap.add_argument("--suffix", default="_fs", help="--retimbre: appended to each copied take's name (default _fs)")
    ap.add_argument("--only-pieces", nargs="*", default=None, help="--retimbre: copy only these pieces")
    ap.add_argument("--with-originals", action="store_true",
                    help="--retimbre: also hard-link the original takes into OUT_DIR")
    return ap


def main(argv: list[str] | None = None) -> int:
    """``violin-synth``: write a synthetic dataset (see :func:`make_dataset`)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.retimbre is not None:
        try:
            paths = retimbre_dataset(args.retimbre, args.out_dir, args.suffix, args.only_pieces, args.with_originals,
                                     args.overwrite)  # fmt: skip
        except ValueError as e:
            print(f"violin-synth: error: {' '.join(str(e).split())}", file=sys.stderr)
            return 2
        print(f"{len(paths)} takes rendered with FluidSynth into {args.out_dir}")
        return 0
    from violin_lightning.errors import InputError
    from violin_lightning.validate import check_synth

    formats = tuple(f.strip().lower() for f in (args.markers or "").split(",") if f.strip())
    if args.markers is not None and (not formats or not set(formats) <= {"c3d", "trc"}):
        ap.error(f"--markers {args.markers!r}: give c3d, trc or c3d,trc")
    try:
        check_synth(args)
        paths = make_dataset(
            args.out_dir, n_performers=args.performers, n_pieces=args.pieces, piece_seconds=args.seconds,
            seed=args.seed, source=args.source, workers=args.workers, fps=args.fps, sample_rate=args.sample_rate,
            overwrite=args.overwrite, audio=args.audio, cache_dir=args.cache_dir,
        )  # fmt: skip
    except (InputError, ValueError, ImportError) as e:
        print(f"violin-synth: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    print(f"{len(paths)} takes in {args.out_dir}")
    if args.markers:
        from violin_lightning.data.importers.synthetic_markers import write_recordings

        rec = write_recordings(
            paths,
            args.out_dir / "recordings",
            formats,
            args.marker_noise_mm,
            args.occluded,
            args.seed,
            args.overwrite,
        )
        print(f"{len(rec)} marker recordings in {args.out_dir / 'recordings'}")
    return 0



if __name__ == "__main__":
    sys.exit(main())
