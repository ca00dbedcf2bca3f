"""Violin parts of the music21 corpus as scores (the optional ``corpus`` extra): parsed once per file
into a JSON cache, then validated (:func:`~violin_lightning.data.score.playable.validate_score`)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np

from violin_lightning.data.score import Note, Score
from violin_lightning.data.score.midi import NOT_VIOLIN
from violin_lightning.data.score.playable import validate_score
from violin_lightning.errors import ScoreError, ScoreWarning

#: Bump when the extraction below changes: cached parts of another version are not read.
CORPUS_EXTRACTOR_VERSION = 2
#: Tempo marks outside this range (quarter-note bpm) are clamped into it.
TEMPO_CLAMP_BPM = (40.0, 200.0)
DEFAULT_TEMPO_BPM = 100.0
_CORPUS_SUFFIXES = (".mxl", ".xml", ".musicxml")
_PART_NAME = re.compile(r"<part-name[^>]*>([^<]*)</part-name>")
_FIRST_VIOLIN = re.compile(r"\b(1|i|1st|first|primo)\b\.?", re.IGNORECASE)


def _require_music21():
    try:
        import music21  # noqa: F401
    except ImportError as e:
        raise ImportError(
            "corpus scores need music21, the optional extra: pip install 'violin-lightning[corpus]'"
        ) from e
    return music21


def _decode_xml(raw: bytes) -> str:
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return raw.decode("utf-16", errors="ignore")
    return raw.decode("utf-8", errors="ignore")


def _raw_part_names(path: Path) -> list[str]:
    """Part names read straight from a MusicXML file (fast; no music21 parse)."""
    if path.suffix == ".mxl":
        with zipfile.ZipFile(path) as z:
            names = [
                n for n in z.namelist() if not n.startswith("META-INF") and n.endswith((".xml", ".musicxml"))
            ]
            if not names:
                return []
            text = _decode_xml(z.read(names[0]))
    else:
        text = _decode_xml(path.read_bytes())
    return [m.strip() for m in _PART_NAME.findall(text)]


def _is_violin_name(name: str) -> bool:
    return bool(re.search(r"violin|violino", name, re.IGNORECASE)) and not NOT_VIOLIN.search(name)


def corpus_violin_files() -> list[tuple[str, Path]]:
    """``(corpus-relative path, absolute path)`` of every MusicXML file of the music21 corpus with a
    part named violin/violino, sorted by relative path. Reads part names only (about 1 s)."""
    _require_music21()
    from music21 import corpus

    out = []
    for p in corpus.getPaths():
        p = Path(str(p))
        if p.suffix not in _CORPUS_SUFFIXES:
            continue
        s = p.as_posix()
        rel = s.split("/corpus/", 1)[1] if "/corpus/" in s else p.name
        try:
            names = _raw_part_names(p)
        except (OSError, zipfile.BadZipFile):
            continue
        if any(_is_violin_name(n) for n in names):
            out.append((rel, p))
    return sorted(out)


def _tempo_map(stream) -> tuple[np.ndarray, np.ndarray]:
    """Quarter-length offsets and the seconds at them, from the metronome marks of ``stream``
    (clamped to ``TEMPO_CLAMP_BPM``). Returns knots for piecewise-linear interpolation."""
    from music21 import tempo as m21tempo

    marks: dict[float, float] = {}
    for mm in stream.flatten().getElementsByClass(m21tempo.MetronomeMark):
        try:
            bpm = mm.getQuarterBPM()
        except Exception:  # a mark without a number
            bpm = None
        if bpm is None or not np.isfinite(bpm) or bpm <= 0:
            continue
        marks[float(mm.offset)] = float(np.clip(bpm, *TEMPO_CLAMP_BPM))
    if 0.0 not in marks:
        first = min(marks) if marks else None
        marks[0.0] = marks[first] if first is not None else DEFAULT_TEMPO_BPM
    offs = np.array(sorted(marks))
    bpms = np.array([marks[o] for o in offs])
    secs = np.concatenate([[0.0], np.cumsum(np.diff(offs) * 60.0 / bpms[:-1])])
    # extend one knot far past the end with the last tempo
    offs = np.append(offs, offs[-1] + 1e6)
    secs = np.append(secs, secs[-1] + 1e6 * 60.0 / bpms[-1])
    return offs, secs


def _dynamic_map(part) -> tuple[np.ndarray, np.ndarray]:
    from music21 import dynamics

    offs, vels = [0.0], [80.0]
    for d in part.flatten().getElementsByClass(dynamics.Dynamic):
        scalar = getattr(d, "volumeScalar", None)
        if scalar is None:
            continue
        offs.append(float(d.offset))
        vels.append(float(np.clip(scalar * 127.0, 20, 127)))
    order = np.argsort(offs, kind="stable")
    return np.asarray(offs)[order], np.asarray(vels)[order]


def _slur_groups(part, flat: list) -> np.ndarray:
    """The slur of each element of ``flat`` (the part's notes in order; -1: none). A Slur spanner read from
    MusicXML holds its first and last notes only: the slur covers every note between them."""
    from music21 import spanner as m21spanner

    position = {id(el): k for k, el in enumerate(flat)}
    slur_at = np.full(len(flat), -1)
    slurs = part.spannerBundle.getByClass(m21spanner.Slur) if hasattr(part, "spannerBundle") else []
    for g, sl in enumerate(slurs):
        ks = [position[id(el)] for el in sl.getSpannedElements() if id(el) in position]
        if not ks:
            continue
        span = slur_at[min(ks) : max(ks) + 1]
        span[span < 0] = g
    return slur_at


def part_to_score(part, tempo_source, name: str) -> tuple[Score, int]:
    """Convert one music21 part to a :class:`Score` directly (no MIDI round trip). Ties are merged,
    repeats are not expanded, grace notes are dropped (their count is returned), chords become
    simultaneous notes, dynamics marks set velocities, and Slur spanners set ``Note.slur``.
    ``tempo_source`` is the stream whose metronome marks give the tempo (usually the whole score).
    Returns ``(score, n_grace_dropped)``; the score is not validated."""
    from music21 import chord as m21chord
    from music21 import note as m21note

    t_offs, t_secs = _tempo_map(tempo_source)
    d_offs, d_vels = _dynamic_map(part)
    flat = list(part.flatten().notes)
    slur_at = _slur_groups(part, flat)
    events = []  # [start_ql, end_ql, pitch, velocity, slur]; slur ids are renumbered below
    open_ties: dict[int, int] = {}
    grace = 0
    for k_el, el in enumerate(flat):
        if isinstance(el, m21note.Unpitched):
            continue
        ql = float(el.duration.quarterLength)
        if el.duration.isGrace or ql <= 0:
            grace += 1
            continue
        start = float(el.offset)
        subs = list(el.notes) if isinstance(el, m21chord.Chord) else [el]
        group = int(slur_at[k_el])
        dyn = float(d_vels[max(0, np.searchsorted(d_offs, start, side="right") - 1)])
        accent = 12.0 if any(a.name in ("accent", "strong accent") for a in el.articulations) else 0.0
        for sub in subs:
            if not hasattr(sub, "pitch"):
                continue
            pitch = int(sub.pitch.midi)
            tie = getattr(sub, "tie", None) or getattr(el, "tie", None)
            ttype = tie.type if tie is not None else None
            if ttype in ("continue", "stop") and pitch in open_ties:
                events[open_ties[pitch]][1] = start + ql
                if ttype == "stop":
                    del open_ties[pitch]
                continue
            events.append([start, start + ql, pitch, min(127.0, dyn + accent), group])
            if ttype in ("start", "continue"):
                open_ties[pitch] = len(events) - 1
    if not events:
        return Score([], name), grace
    ev = np.array(events, dtype=np.float64)
    starts = np.interp(ev[:, 0], t_offs, t_secs)
    ends = np.interp(ev[:, 1], t_offs, t_secs)
    renum: dict[int, int] = {}
    notes = []
    for k in np.argsort(starts, kind="stable"):
        g = int(ev[k, 4])
        if g >= 0:
            g = renum.setdefault(g, len(renum))
        notes.append(Note(int(ev[k, 2]), float(starts[k]), float(ends[k]), int(round(ev[k, 3])), g))
    return Score(notes, name), grace


def _cache_file(cache_dir: Path, rel: str, abspath: Path) -> Path:
    try:
        size = abspath.stat().st_size
    except OSError:
        size = -1
    key = hashlib.sha1(f"{rel}|{size}|v{CORPUS_EXTRACTOR_VERSION}".encode()).hexdigest()[:12]
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", rel)
    return cache_dir / f"m21v{CORPUS_EXTRACTOR_VERSION}_{slug}_{key}.json"


def _write_json_atomic(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _extract_file(rel: str, abspath: Path) -> dict:
    """Parse one corpus file and extract its violin parts (raw, unvalidated)."""
    from music21 import converter

    record = {"corpus_path": rel, "extractor_version": CORPUS_EXTRACTOR_VERSION, "parts": [], "skipped": []}
    try:
        s = converter.parse(str(abspath))
    except Exception as e:  # music21 raises many kinds on malformed files
        record["skipped"].append({"part": None, "error": f"{type(e).__name__}: {e}"})
        return record
    violin_index = 0
    for k, part in enumerate(getattr(s, "parts", [])):
        pname = (part.partName or "").strip()
        if not _is_violin_name(pname):
            continue
        violin_index += 1
        name = (
            f"{Path(rel).with_suffix('').as_posix().replace('/', '_')}_{re.sub(r'[^A-Za-z0-9]+', '', pname)}"
        )
        try:
            score, grace = part_to_score(part, s, name)
        except Exception as e:  # a malformed part (repeats, spanners) is skipped, not fatal
            record["skipped"].append({"part": pname, "error": f"{type(e).__name__}: {e}"})
            continue
        if not score.notes:
            record["skipped"].append({"part": pname, "error": "no notes"})
            continue
        first = violin_index == 1 or bool(
            _FIRST_VIOLIN.search(pname.replace("Violin", "").replace("Violino", ""))
        )
        d = score.to_dict()
        d["meta"] = {
            "source": "music21",
            "corpus_path": rel,
            "part_index": k,
            "part_name": pname,
            "first_violin": first,
            "grace_notes_dropped": grace,
        }
        record["parts"].append(d)
    return record


def _cached_record(cache_dir: Path, rel: str, abspath) -> dict:
    """The parts of one corpus file, from its cache file when that holds this extractor's version for this path,
    else parsed (:func:`_extract_file`) and cached (written atomically)."""
    cf = _cache_file(cache_dir, rel, abspath)
    record = None
    if cf.exists():
        try:
            record = json.loads(cf.read_text())
            if record.get("extractor_version") != CORPUS_EXTRACTOR_VERSION or record.get("corpus_path") != rel:
                record = None
        except (OSError, json.JSONDecodeError):
            record = None
    if record is None:
        record = _extract_file(rel, abspath)
        _write_json_atomic(cf, record)
    return record


def corpus_scores(
    cache_dir: str | os.PathLike, max_parts: int | None = None, parts: str = "violin", policy: str = "transpose",
    progress: bool = True,
) -> list[Score]:  # fmt: skip
    """Violin parts of the music21 corpus as validated scores.

    ``parts="violin"`` gives every violin part (first and second violins), ``"first"`` only the
    first violin of each piece. Files are visited in sorted corpus-path order and parsing stops once
    ``max_parts`` parts are collected. Each parsed file's parts are cached as one JSON file under
    ``cache_dir`` (keyed by corpus path, file size and ``CORPUS_EXTRACTOR_VERSION``; written
    atomically), so only the first call pays for music21's parsing (about 18 min for the whole
    corpus on 2 cores). A part that fails to extract is skipped with a warning. Validation repairs
    are summarised in one :class:`ScoreWarning` per part and in ``meta["validation"]``.

    Raises ``ImportError`` with an install hint when music21 is absent.
    """
    _require_music21()
    if parts not in ("violin", "first"):
        raise ValueError(f"parts must be 'violin' or 'first', got {parts!r}")
    from tqdm.auto import tqdm

    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    files = corpus_violin_files()
    out: list[Score] = []
    bar = tqdm(files, desc="corpus violin parts", unit="file", disable=not progress)
    for rel, abspath in bar:
        if max_parts is not None and len(out) >= max_parts:
            break
        record = _cached_record(cache_dir, rel, abspath)
        for sk in record.get("skipped", []):
            warnings.warn(
                f"corpus file {rel!r}: skipped part {sk['part']!r}: {sk['error']}", ScoreWarning, stacklevel=2
            )
        for d in record["parts"]:
            if max_parts is not None and len(out) >= max_parts:
                break
            if parts == "first" and not d["meta"].get("first_violin", False):
                continue
            score = Score.from_dict(d)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", ScoreWarning)
                    score = validate_score(score, policy=policy)
            except ScoreError as e:
                warnings.warn(f"corpus file {rel!r}: part refused: {e}", ScoreWarning, stacklevel=2)
                continue
            fixes = {k: v for k, v in score.meta["validation"].items() if k != "policy"}
            if fixes:
                warnings.warn(f"corpus part {score.name!r} repaired: {fixes}", ScoreWarning, stacklevel=2)
            out.append(score)
        bar.set_postfix(parts=len(out))
    bar.close()
    return out
