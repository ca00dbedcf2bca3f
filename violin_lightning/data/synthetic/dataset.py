"""Synthetic datasets: ``make_dataset`` writes performers × pieces takes of the synthetic violinist
(``violin-synth``, :mod:`violin_lightning.commands.synth`, is its command line)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from violin_lightning.data.score import Score
from violin_lightning.data.score.corpus import corpus_scores
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.score.midi import score_from_midi
from violin_lightning.data.synthetic.performance import synthesize_take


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



def retimbre_dataset(
    src: str | Path, dst: str | Path, suffix: str = "_fs", only_pieces: list[str] | None = None,
    with_originals: bool = False, overwrite: bool = False,
) -> list[Path]:
    """Copy the takes of ``src`` into ``dst`` with their audio rendered by FluidSynth (a General MIDI violin) from
    their MIDI: the same motion, MIDI and metadata, another timbre (``violin-synth DST --retimbre SRC``). Take
    ``<name>`` becomes ``<name><suffix>`` (the same piece, so the same split); ``only_pieces`` limits the copy to
    those pieces; ``with_originals`` also hard-links the original takes into ``dst`` (a mix of timbres to train
    on). Existing copies are kept unless ``overwrite``. A ``ValueError`` when FluidSynth or a GM soundfont is
    missing or ``src`` holds no take. Returns the written take directories, sorted."""
    import os

    from tqdm.auto import tqdm

    from violin_lightning.data.audio import fluidsynth_available, render_fluidsynth
    from violin_lightning.data.take import Take, find_takes

    if not fluidsynth_available():
        raise ValueError("--retimbre needs the fluidsynth command and a GM soundfont "
                         "(apt install fluidsynth fluid-soundfont-gm)")  # fmt: skip
    takes = find_takes(src)
    if not takes:
        raise ValueError(f"{src}: no takes to re-render (a take is a folder with motion.npz, audio, score.mid)")
    out, written = Path(dst), []
    for d in tqdm(takes, desc="FluidSynth", unit="take"):
        t = Take.load(d)
        if only_pieces is not None and t.piece not in only_pieces:
            continue
        target = out / (d.name + suffix)
        written.append(target)
        if not (target.exists() and not overwrite):
            t.audio = render_fluidsynth(Score.from_pretty_midi(t.midi, name=t.piece), sample_rate=t.sample_rate,
                                        duration=t.duration)  # fmt: skip
            t.name = target.name
            t.extra = dict(t.extra, audio="fluidsynth")
            t.save(target, overwrite=overwrite)
        if with_originals and not (out / d.name).exists():
            (out / d.name).mkdir(parents=True)
            for f in d.iterdir():
                if f.is_file():
                    os.link(f, out / d.name / f.name)
    return sorted(written)
