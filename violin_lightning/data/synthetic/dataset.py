"""Synthetic datasets: ``make_dataset`` writes performers × pieces takes of the synthetic violinist,
and ``violin-synth`` (:func:`main`, also ``python -m violin_lightning.data.synthetic``) is its command
line."""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from violin_lightning.data.score import Score
from violin_lightning.data.score.corpus import corpus_scores
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.score.midi import score_from_midi
from violin_lightning.data.synthetic.performance import AUDIO_BACKENDS, synthesize_take


def _scores_for(
    source: str, n_pieces: int, piece_seconds: float, seed: int, cache_dir: Path | None
) -> list[Score]:
    """The dataset's pieces from ``source`` (see :func:`make_dataset`)."""
    if source == "melody":
        return [
            generate_melody(seed * 1000 + i, piece_seconds, name=f"melody_{seed:03d}_{i:03d}")
            for i in range(n_pieces)
        ]
    if source == "corpus":
        cache = cache_dir if cache_dir is not None else Path.home() / ".cache" / "violin_lightning" / "corpus"
        parts = corpus_scores(cache, max_parts=n_pieces, progress=False)
        return [excerpt(p, piece_seconds) for p in parts[:n_pieces]]
    src = Path(source)
    if not src.is_dir():
        raise ValueError(
            f"source must be 'melody', 'corpus' or a directory of MIDI files; {source!r} is none of them"
        )
    files = sorted([*src.glob("*.mid"), *src.glob("*.midi")])
    if not files:
        raise ValueError(f"{src}: no .mid/.midi files")
    return [excerpt(score_from_midi(f), piece_seconds) for f in files[:n_pieces]]


def excerpt(score: Score, seconds: float) -> Score:
    """The notes of ``score`` that end within its first ``seconds`` (from its first onset)."""
    if not score.notes:
        return score
    t0 = min(n.start for n in score.notes)
    kept = [n for n in score.notes if n.end - t0 <= seconds]
    return Score(kept or score.notes[:1], score.name, dict(score.meta)).shifted(-t0)


def _make_one(job: tuple) -> str:
    score, performer, seed, out, fps, sample_rate, n_performers, overwrite, audio = job
    take = synthesize_take(
        score, performer, seed, fps=fps, sample_rate=sample_rate, n_performers=n_performers, audio=audio
    )
    return str(take.save(out, overwrite=overwrite))


def make_dataset(
    out_dir: str | Path,
    n_performers: int = 6,
    n_pieces: int = 12,
    piece_seconds: float = 30.0,
    seed: int = 0,
    source: str = "melody",
    workers: int = 1,
    fps: int = 60,
    sample_rate: int = 24000,
    overwrite: bool = False,
    audio: str = "numpy",
    cache_dir: str | Path | None = None,
) -> list[Path]:
    """Write ``n_performers × n_pieces`` synthetic takes under ``out_dir`` (one directory per take,
    ``p{performer}_{piece}``, written with :meth:`Take.save`), with a progress bar.

    ``source``: ``"melody"`` (seeded :func:`~violin_lightning.data.score.melody.generate_melody` pieces of
    about ``piece_seconds``), ``"corpus"`` (music21 corpus violin parts, cut to ``piece_seconds``;
    needs the ``corpus`` extra; parts are cached under ``cache_dir``) or a directory of MIDI files.
    Every performer plays every piece; take ``(performer p, piece i)`` uses seed
    ``seed·100003 + i·101 + p``. Existing takes are kept unless ``overwrite``. Returns the take
    directories, sorted.
    """
    from tqdm.auto import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scores = _scores_for(source, n_pieces, piece_seconds, seed, Path(cache_dir) if cache_dir else None)
    jobs, paths = [], []
    for i, score in enumerate(scores):
        for p in range(n_performers):
            path = out / f"p{p}_{score.name}"
            paths.append(path)
            if path.exists() and not overwrite:
                continue
            jobs.append(
                (
                    score,
                    p,
                    seed * 100003 + i * 101 + p,
                    path,
                    fps,
                    sample_rate,
                    n_performers,
                    overwrite,
                    audio,
                )
            )
    bar = tqdm(total=len(jobs), desc="synthetic takes", unit="take", disable=not jobs)
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for _ in pool.map(_make_one, jobs):
                bar.update()
    else:
        for job in jobs:
            _make_one(job)
            bar.update()
    bar.close()
    return sorted(paths)


def main(argv: list[str] | None = None) -> int:
    """``violin-synth``: write a synthetic dataset (see :func:`make_dataset`)."""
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
    args = ap.parse_args(argv)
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
