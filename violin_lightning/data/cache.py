"""The prepared cache: per-take, memory-mapped feature arrays, splits and normalisation statistics.

``prepare(data_dir, cache_dir, feature_cfg)`` (CLI ``violin-prepare``) turns every take under
``data_dir`` into one cache entry::

    <cache_dir>/
      takes/<take>-<key>/          one entry per take and feature config
        motion.npy   [F, 77, 3] float32  model tensor, violin-local, metres (gaps filled, see below)
        violin.npy   [F, 4, 3]  float32  the violin's world pose (exact inverse to the world)
        mel.npy      [F, n_mels] float32 log-mel (features.mel_spectrogram), not normalised
        midi.npy     [F, 3, P]  float32  rolls (features.midi_rolls)
        valid.npy    [F] bool            False on unfilled gaps
        guide.npy    [F, 18] float32     the guide planned from the take's own MIDI (data.guide.Guide.features)
        guide_points.npy [F, 2, 3] float32  its stop point (of the stopping finger) and the bow's contact point
                                         on the played string (violin frame; zeros where there is none)
        info.json    name, performer, piece, n_frames, the gap report, the take's file stamps
        COMPLETE     written last; an entry without it is never read (it is rebuilt)
      stats-<key>.npz              per-channel mean/std of motion and mel, training split only
      manifest-<key>.json          the takes, splits and stats of one (data_dir, config, split)

**Keys.** An entry's key hashes (BLAKE2b) the cache format version, the feature config and the
*full content* of the take's four files (motion.npz, audio.wav, score.mid, meta.json). Any change
of a file or of the config gives a new key, hence a new entry: a stale entry is never read. Old
entries are left in place (``--prune`` removes entries no manifest of this run refers to).
Reading a manifest (:func:`load_manifest`, every DDP rank) re-checks the cheap stamps (size and
mtime of each take file) and refuses a manifest whose takes changed since it was written.

**Atomic writes.** An entry is written into a temporary directory ``takes/.tmp-*``, the
``COMPLETE`` marker last, then renamed into place. Manifests and stats are written to a temporary
file and renamed. An interrupted prepare leaves only ``.tmp-*`` directories, which are ignored and
removed by the next prepare. Entries whose arrays fail to open with the recorded shapes (a
truncated or corrupt ``.npy``) are rebuilt.

**Gaps.** NaN runs in a take (marker occlusion) of up to ``max_gap_frames`` frames inside the
take are filled by linear interpolation per coordinate in the world (rotation rows are projected
back onto SO(3)) and count as valid. Longer runs and runs touching the first or last frame are
filled the same way (so every value is finite) but marked invalid (``valid`` False).

**Errors.** A bad take raises one :class:`PrepareError` naming the take (default
``on_error="raise"``); with ``on_error="skip"`` it is left out, and reported.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data import features
from violin_lightning.data import guide as guide_mod
from violin_lightning.data.take import TAKE_FILES, Take, find_takes, incomplete_takes
from violin_lightning.errors import PrepareError, TakeError

CACHE_VERSION = 2
COMPLETE = "COMPLETE"
INFO = "info.json"
#: Array files of an entry: name -> (trailing shape given the feature config, dtype).
ARRAYS = ("motion", "violin", "mel", "midi", "valid", "guide", "guide_points")
#: std floor for normalisation statistics (a constant channel would otherwise divide by zero).
STD_FLOOR = 1e-4
SPLITS = ("train", "val", "test")

DEFAULT_FEATURES: dict = {
    "fps": 60,
    "sample_rate": 24000,
    "n_mels": 128,
    "n_fft": None,
    "fmin": 30.0,
    "fmax": None,
    "pitch_min": features.DEFAULT_PITCH_MIN,
    "pitch_max": features.DEFAULT_PITCH_MAX,
    "max_gap_frames": 15,
}
DEFAULT_SPLIT: dict = {"val_fraction": 0.15, "test_fraction": 0.15, "seed": 0, "split_file": None}


# --- configuration --------------------------------------------------------------------------


def feature_config(cfg: dict | None = None) -> dict:
    """The complete feature config: :data:`DEFAULT_FEATURES` updated with ``cfg`` (unknown keys raise)."""
    out = dict(DEFAULT_FEATURES)
    for k, v in (cfg or {}).items():
        if k not in out:
            raise ValueError(f"unknown feature config key {k!r} (known: {sorted(out)})")
        out[k] = v
    out["fps"] = int(out["fps"])
    out["sample_rate"] = features.feature_sample_rate(out["sample_rate"], out["fps"], out["sample_rate"])
    out["n_mels"] = int(out["n_mels"])
    out["pitch_min"], out["pitch_max"] = int(out["pitch_min"]), int(out["pitch_max"])
    out["max_gap_frames"] = int(out["max_gap_frames"])
    out["fmin"] = float(out["fmin"])
    if out["fmax"] is not None:
        out["fmax"] = float(out["fmax"])
    if out["n_fft"] is not None:
        out["n_fft"] = int(out["n_fft"])
    if out["pitch_max"] < out["pitch_min"]:
        raise ValueError(f"pitch_max {out['pitch_max']} < pitch_min {out['pitch_min']}")
    return out


def split_config(split: dict | None = None) -> dict:
    out = dict(DEFAULT_SPLIT)
    for k, v in (split or {}).items():
        if k not in out:
            raise ValueError(f"unknown split config key {k!r} (known: {sorted(out)})")
        out[k] = v
    out["val_fraction"], out["test_fraction"] = float(out["val_fraction"]), float(out["test_fraction"])
    out["seed"] = int(out["seed"])
    if out["split_file"] is not None:
        out["split_file"] = str(Path(out["split_file"]).resolve())
    val, test = out["val_fraction"], out["test_fraction"]
    if not (0 <= val < 1 and 0 <= test < 1 and val + test < 1):
        raise ValueError(f"split fractions val={out['val_fraction']} test={out['test_fraction']} must be "
                         f"in [0, 1) and sum < 1")
    return out


def _digest(obj) -> str:
    return hashlib.blake2b(json.dumps(obj, sort_keys=True, default=str).encode(), digest_size=16).hexdigest()


def _hash_file(path: Path, h) -> None:
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)


def file_stamps(take_dir: Path) -> dict[str, list[int]]:
    """``{file: [size, mtime_ns]}`` of a take's files (the cheap staleness check)."""
    out = {}
    for name in TAKE_FILES:
        st = (take_dir / name).stat()
        out[name] = [int(st.st_size), int(st.st_mtime_ns)]
    return out


def take_key(take_dir: Path, cfg: dict) -> str:
    """Entry key: BLAKE2b over the format version, the feature config and every take file's bytes."""
    h = hashlib.blake2b(digest_size=12)
    h.update(f"violin-cache-v{CACHE_VERSION}".encode())
    h.update(json.dumps(cfg, sort_keys=True).encode())
    for name in TAKE_FILES:
        p = take_dir / name
        if not p.is_file():
            raise TakeError(p, "missing file")
        h.update(name.encode())
        h.update(str(p.stat().st_size).encode())
        _hash_file(p, h)
    return h.hexdigest()


# --- gaps ------------------------------------------------------------------------------------


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    f = np.concatenate([[False], np.asarray(flags, bool), [False]]).astype(np.int8)
    d = np.diff(f)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def project_so3(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (``det = +1``) to each ``[..., 3, 3]`` matrix (SVD)."""
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


def fill_gaps(
    joints: np.ndarray, violin: np.ndarray, bow: np.ndarray, max_gap_frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    """Fill NaN gaps (see module doc). Returns ``(joints, violin, bow, valid [F] bool, report)``.

    ``report``: ``gaps`` (runs), ``filled_runs``/``filled_frames`` (interpolated, valid),
    ``masked_runs``/``masked_frames`` (invalid). ``ValueError`` if a coordinate is never observed.
    """
    F = joints.shape[0]
    parts = [np.asarray(a, np.float64).reshape(F, -1) for a in (joints, violin, bow)]
    X = np.concatenate(parts, axis=1)  # [F, D]
    bad = np.isnan(X).any(axis=1)
    runs = _runs(bad)
    valid = ~bad
    rep = {"gaps": len(runs), "filled_runs": 0, "filled_frames": 0, "masked_runs": 0, "masked_frames": 0}
    if runs:
        frames = np.arange(F, dtype=np.float64)
        cols = np.flatnonzero(np.isnan(X).any(axis=0))
        for c in cols:
            ok = ~np.isnan(X[:, c])
            if not ok.any():
                n_j = sk.J * 3
                what = f"joint {sk.JOINTS[c // 3]}" if c < n_j else ("violin pose" if c < n_j + 12 else "bow pose")
                raise ValueError(f"{what} is NaN in every frame")
            X[~ok, c] = np.interp(frames[~ok], frames[ok], X[ok, c])
        for s, e in runs:
            if e - s <= max_gap_frames and s > 0 and e < F:
                valid[s:e] = True
                rep["filled_runs"] += 1
                rep["filled_frames"] += e - s
            else:
                rep["masked_runs"] += 1
                rep["masked_frames"] += e - s
    nj = sk.J * 3
    j = X[:, :nj].reshape(F, sk.J, 3)
    v = X[:, nj : nj + 12].reshape(F, 4, 3).copy()
    b = X[:, nj + 12 :].reshape(F, 4, 3).copy()
    if bad.any():
        for pose in (v, b):
            pose[bad, :3, :] = project_so3(pose[bad, :3, :])
    return j.astype(np.float32), v.astype(np.float32), b.astype(np.float32), valid, rep


# --- one entry ------------------------------------------------------------------------------


def _expected_shapes(n: int, cfg: dict) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    P = cfg["pitch_max"] - cfg["pitch_min"] + 1
    return {
        "motion": ((n, sk.N_ROWS, 3), np.dtype(np.float32)),
        "violin": ((n, 4, 3), np.dtype(np.float32)),
        "mel": ((n, cfg["n_mels"]), np.dtype(np.float32)),
        "midi": ((n, 3, P), np.dtype(np.float32)),
        "valid": ((n,), np.dtype(bool)),
        "guide": ((n, guide_mod.N_FEATURES), np.dtype(np.float32)),
        "guide_points": ((n, 2, 3), np.dtype(np.float32)),
    }


def compute_entry(take: Take, cfg: dict) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays of one entry and its gap report. Raises ``ValueError`` on unusable data."""
    if take.fps != cfg["fps"]:
        raise ValueError(f"take has {take.fps} fps but the feature config asks for {cfg['fps']} "
                         f"(motion is not resampled)")
    F = take.n_frames
    joints, violin, bow, valid, rep = fill_gaps(take.joints, take.violin, take.bow, cfg["max_gap_frames"])
    motion = geometry.to_model_tensor(joints, bow, violin).astype(np.float32)
    mel = features.mel_spectrogram(
        take.audio, take.sample_rate, cfg["fps"], n_mels=cfg["n_mels"], target_sr=cfg["sample_rate"],
        n_fft=cfg["n_fft"], fmin=cfg["fmin"], fmax=cfg["fmax"], n_frames=F,
    )  # fmt: skip
    notes = features.notes_array(take.midi)
    rolls = features.midi_rolls(notes, F, cfg["fps"], cfg["pitch_min"], cfg["pitch_max"])
    rep["notes"] = int(notes.shape[0])
    pitch = np.rint(notes[:, 2])
    rep["notes_in_range"] = int(((pitch >= cfg["pitch_min"]) & (pitch <= cfg["pitch_max"])).sum())
    arrays = {"motion": motion, "violin": violin, "mel": mel, "midi": rolls, "valid": valid}
    arrays["guide"], arrays["guide_points"] = guide_mod.training_arrays(notes, F, cfg["fps"])
    for k, a in arrays.items():
        if k != "valid" and not np.isfinite(a).all():
            raise ValueError(f"non-finite values in computed {k}")
    return arrays, rep


def _build_entry(take_dir: str, entry_dir: str, cfg: dict) -> dict:
    """Load, compute and atomically write one entry. Returns its info dict. Runs in a worker."""
    take_dir_p, entry = Path(take_dir), Path(entry_dir)
    t0 = time.perf_counter()
    try:
        stamps = file_stamps(take_dir_p)
        take = Take.load(take_dir_p)
        arrays, rep = compute_entry(take, cfg)
    except TakeError as e:
        raise PrepareError(f"take {take_dir_p.name} ({take_dir_p}): {e.problem} [{e.path.name}]") from e
    except Exception as e:
        raise PrepareError(f"take {take_dir_p.name} ({take_dir_p}): {type(e).__name__}: {e}") from e
    info = {
        "name": take_dir_p.name,
        "take_dir": str(take_dir_p.resolve()),
        "performer": take.performer,
        "piece": take.piece,
        "source": take.source,
        "fps": take.fps,
        "n_frames": take.n_frames,
        "duration_s": take.duration,
        "stamps": stamps,
        "report": rep,
        "cache_version": CACHE_VERSION,
    }
    entry.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{entry.name}-{os.getpid()}-", dir=entry.parent))
    try:
        for k, a in arrays.items():
            np.save(tmp / f"{k}.npy", a)
        (tmp / INFO).write_text(json.dumps(info, indent=1))
        (tmp / COMPLETE).write_text(str(CACHE_VERSION))
        if entry.exists():  # an incomplete or corrupt entry from before
            shutil.rmtree(entry, ignore_errors=True)
        try:
            os.rename(tmp, entry)
        except OSError:
            if entry_ok(entry, cfg) is None:  # nobody else completed it meanwhile
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    info["seconds"] = time.perf_counter() - t0
    return info


def entry_ok(entry: Path, cfg: dict) -> dict | None:
    """The info of a complete entry whose arrays open with the recorded shapes, else ``None``."""
    if not (entry / COMPLETE).is_file():
        return None
    try:
        info = json.loads((entry / INFO).read_text())
        for k, (shape, dtype) in _expected_shapes(int(info["n_frames"]), cfg).items():
            a = np.load(entry / f"{k}.npy", mmap_mode="r", allow_pickle=False)
            if a.shape != shape or a.dtype != dtype:
                return None
            del a
    except Exception:
        return None
    return info


def open_entry(entry: Path, cfg: dict, name: str = "") -> dict[str, np.ndarray]:
    """Memory-map an entry's arrays (read-only). Raises :class:`PrepareError` naming the take."""
    if not (entry / COMPLETE).is_file():
        raise PrepareError(f"take {name or entry.name}: cache entry {entry} is incomplete; run violin-prepare")
    out = {}
    for k in ARRAYS:
        try:
            out[k] = np.load(entry / f"{k}.npy", mmap_mode="r", allow_pickle=False)
        except Exception as e:
            raise PrepareError(
                f"take {name or entry.name}: cache file {entry / (k + '.npy')} is unreadable "
                f"({type(e).__name__}: {e}); run violin-prepare to rebuild it"
            ) from e
    return out


# --- splits ----------------------------------------------------------------------------------


def make_splits(
    takes: list[dict], val_fraction: float = 0.15, test_fraction: float = 0.15, seed: int = 0,
    split_file: str | None = None
) -> dict[str, list[str]]:
    """Pieces per split: ``{"train": [...], "val": [...], "test": [...]}`` (sorted piece names).

    No piece is in two splits. From ``split_file`` (JSON of that shape; every piece of the data must
    be listed) or, otherwise, seeded: the piece counts per split are ``round(fraction * n_pieces)``
    (at least one for a non-zero fraction), and among 512 seeded random partitions with those counts
    the one whose per-performer frame shares are closest (sum of absolute differences) to the
    fractions is chosen (stratified over performers). ``takes``: dicts with piece, performer, n_frames.
    """
    pieces = sorted({t["piece"] for t in takes})
    if split_file is not None:
        return _splits_from_file(Path(split_file), pieces)
    n = len(pieces)
    counts = {}
    for s, frac in (("test", test_fraction), ("val", val_fraction)):
        counts[s] = 0 if frac <= 0 else max(1, int(round(frac * n)))
    counts["train"] = n - counts["val"] - counts["test"]
    if counts["train"] < 1:
        raise PrepareError(
            f"{n} piece(s) cannot be split into train/val/test with fractions val={val_fraction} "
            f"test={test_fraction} (every split with a non-zero fraction needs a piece, train at least one)"
        )
    performers = sorted({t["performer"] for t in takes})
    pi = {p: i for i, p in enumerate(pieces)}
    qi = {p: i for i, p in enumerate(performers)}
    frames = np.zeros((n, len(performers)))
    for t in takes:
        frames[pi[t["piece"]], qi[t["performer"]]] += t["n_frames"]
    per_perf = frames.sum(0)
    per_perf[per_perf == 0] = 1
    target = {"train": 1 - val_fraction - test_fraction, "val": val_fraction, "test": test_fraction}
    rng = np.random.default_rng(seed)
    best, best_err = None, np.inf
    for _ in range(512):
        order = rng.permutation(n)
        assign = {"test": order[: counts["test"]], "val": order[counts["test"] : counts["test"] + counts["val"]]}
        assign["train"] = order[counts["test"] + counts["val"] :]
        err = sum(np.abs(frames[idx].sum(0) / per_perf - target[s]).sum() for s, idx in assign.items())
        if err < best_err - 1e-12:
            best, best_err = assign, err
    return {s: sorted(pieces[i] for i in best[s]) for s in SPLITS}


def _splits_from_file(path: Path, pieces: list[str]) -> dict[str, list[str]]:
    """The splits of a split file (JSON ``{"train": [...], "val": [...], "test": [...]}``) over ``pieces``: a
    :class:`PrepareError` names the file when it is unreadable, a piece is in two splits or one is in none."""
    try:
        spec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PrepareError(f"split file {path}: unreadable ({e})") from e
    if not isinstance(spec, dict) or set(spec) - set(SPLITS):
        raise PrepareError(f"split file {path}: expected a JSON object with keys {SPLITS}")
    out = {s: sorted(str(p) for p in spec.get(s, [])) for s in SPLITS}
    seen: dict[str, str] = {}
    for s in SPLITS:
        for p in out[s]:
            if p in seen:
                raise PrepareError(f"split file {path}: piece {p!r} is in both {seen[p]!r} and {s!r}")
            seen[p] = s
    missing = [p for p in pieces if p not in seen]
    if missing:
        raise PrepareError(f"split file {path}: pieces {missing} of the dataset are in no split")
    return {s: [p for p in out[s] if p in set(pieces)] for s in SPLITS}


# --- stats -----------------------------------------------------------------------------------


def compute_stats(entries: list[Path], cfg: dict) -> dict[str, np.ndarray]:
    """Per-channel mean/std over the valid frames of ``entries`` (float64 sums, float32 results).

    ``motion_mean/std [77, 3]``, ``mel_mean/std [n_mels]``, ``n_frames`` (frames used). std is the
    population std, floored at :data:`STD_FLOOR`.
    """
    sm = np.zeros((sk.N_ROWS, 3))
    sm2 = np.zeros((sk.N_ROWS, 3))
    se = np.zeros(cfg["n_mels"])
    se2 = np.zeros(cfg["n_mels"])
    n = 0
    for e in entries:
        a = open_entry(e, cfg)
        v = np.asarray(a["valid"])
        for s in range(0, v.shape[0], 8192):
            vv = v[s : s + 8192]
            m = np.asarray(a["motion"][s : s + 8192][vv], np.float64)
            me = np.asarray(a["mel"][s : s + 8192][vv], np.float64)
            sm += m.sum(0)
            sm2 += (m * m).sum(0)
            se += me.sum(0)
            se2 += (me * me).sum(0)
            n += int(vv.sum())
    if n == 0:
        raise PrepareError("no valid training frames to compute normalisation statistics from")
    mm, em = sm / n, se / n
    ms = np.sqrt(np.maximum(sm2 / n - mm * mm, 0.0))
    es = np.sqrt(np.maximum(se2 / n - em * em, 0.0))
    return {
        "motion_mean": mm.astype(np.float32),
        "motion_std": np.maximum(ms, STD_FLOOR).astype(np.float32),
        "mel_mean": em.astype(np.float32),
        "mel_std": np.maximum(es, STD_FLOOR).astype(np.float32),
        "n_frames": np.int64(n),
    }


# --- manifest --------------------------------------------------------------------------------


@dataclass
class TakeEntry:
    name: str
    performer: str
    piece: str
    n_frames: int
    split: str
    entry: str  # directory of the cache entry
    take_dir: str
    stamps: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)


@dataclass
class Manifest:
    """What a prepare produced: the takes (sorted by name), their splits, the stats."""

    cache_dir: str
    data_dir: str
    feature_cfg: dict
    split_cfg: dict
    takes: list[TakeEntry]
    splits: dict[str, list[str]]  # pieces per split
    stats_file: str
    skipped: list[dict] = field(default_factory=list)
    _stats: dict | None = field(default=None, repr=False)

    @property
    def stats(self) -> dict[str, np.ndarray]:
        """``motion_mean/std [77,3]``, ``mel_mean/std [n_mels]`` float32 (training split only)."""
        if self._stats is None:
            with np.load(self.stats_file) as z:
                self._stats = {k: z[k] for k in ("motion_mean", "motion_std", "mel_mean", "mel_std")}
        return self._stats

    def split_takes(self, split: str) -> list[TakeEntry]:
        return [t for t in self.takes if t.split == split]

    def to_json(self) -> dict:
        d = asdict(self)
        d.pop("_stats")
        return d

    @classmethod
    def from_json(cls, d: dict) -> Manifest:
        d = dict(d)
        d["takes"] = [TakeEntry(**t) for t in d["takes"]]
        return cls(**d)


def _atomic_write_bytes(path: Path, write) -> None:
    from violin_lightning.utils import atomic_write

    atomic_write(path, write)


def manifest_path(data_dir: Path, cache_dir: Path, cfg: dict, split: dict) -> Path:
    return Path(cache_dir) / f"manifest-{_digest([str(Path(data_dir).resolve()), cfg, split])}.json"


def prepare(
    data_dir: os.PathLike | str,
    cache_dir: os.PathLike | str,
    feature_cfg: dict | None = None,
    workers: int = 1,
    split: dict | None = None,
    on_error: str = "raise",
    progress: bool = True,
    report: bool = True,
    prune: bool = False,
) -> Manifest:
    """Prepare every take under ``data_dir`` into ``cache_dir``; returns the :class:`Manifest`.

    ``feature_cfg``: keys of :data:`DEFAULT_FEATURES`; ``split``: keys of :data:`DEFAULT_SPLIT`.
    ``workers`` processes build entries in parallel (a tqdm bar shows progress); up-to-date entries
    are reused. ``on_error``: ``"raise"`` (one :class:`PrepareError` naming the take) or ``"skip"``
    (left out and listed in ``Manifest.skipped``). Prints a per-take report when ``report``.
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    cfg = feature_config(feature_cfg)
    scfg = split_config(split)
    data_dir, cache_dir = Path(data_dir), Path(cache_dir)
    take_dirs, partial = _dataset_takes(data_dir, on_error)
    root = cache_dir / "takes"
    root.mkdir(parents=True, exist_ok=True)
    _remove_stale_writes(root)
    skipped: list[dict] = []
    for folder, files in partial:
        skipped.append({"name": folder.name, "error": f"take folder {folder} has {', '.join(files)} but no meta.json"})
        warnings.warn(skipped[-1]["error"] + "; left out", stacklevel=2)
    entries, infos, status, todo = _match_entries(take_dirs, root, cfg, on_error, progress, skipped)
    t0 = time.perf_counter()
    if todo:
        for name, e in _build_entries(todo, cfg, workers, on_error, progress, infos):
            skipped.append({"name": name, "error": str(e)})
            status[name] = "skipped"
    build_s = time.perf_counter() - t0
    takes, splits = _split_takes(data_dir, infos, entries, scfg, len(skipped))
    man = Manifest(
        cache_dir=str(cache_dir.resolve()), data_dir=str(data_dir.resolve()), feature_cfg=cfg, split_cfg=scfg,
        takes=takes, splits=splits, stats_file=str(_training_stats(data_dir, cache_dir, cfg, takes).resolve()),
        skipped=skipped,
    )  # fmt: skip
    mpath = manifest_path(data_dir, cache_dir, cfg, scfg)
    _atomic_write_bytes(mpath, lambda tmp: Path(tmp).write_text(json.dumps(man.to_json(), indent=1)))
    if prune:
        _prune_entries(cache_dir, {Path(t.entry).name for t in takes})
    if report:
        print(format_report(man, status, build_s))
    return man


def _dataset_takes(data_dir: Path, on_error: str) -> tuple[list[Path], list[tuple[Path, list[str]]]]:
    """``(take_dirs, partial)``: the take folders under ``data_dir`` and the folders with take files
    but no ``meta.json`` (an error unless ``on_error`` is ``"skip"``); no takes, or two of one name,
    is an error."""
    try:
        take_dirs = find_takes(data_dir)
    except TakeError as e:
        raise PrepareError(f"dataset {data_dir}: {e.problem}") from e
    partial = incomplete_takes(data_dir)
    if partial and on_error == "raise":
        folder, files = partial[0]
        raise PrepareError(f"take folder {folder} has {', '.join(files)} but no meta.json "
                           f"({len(partial)} such folders); "
                           "add it or run with --on-error skip")  # fmt: skip
    if not take_dirs:
        raise PrepareError(f"dataset {data_dir}: no takes found (no */meta.json)")
    names = [p.name for p in take_dirs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PrepareError(f"dataset {data_dir}: take names must be unique, repeated: {dup}")
    return take_dirs, partial


def _remove_stale_writes(root: Path) -> None:
    """Remove interrupted entry writes (``.tmp-*``, never read): older than an hour, or whose writer
    is gone."""
    for stale in root.glob(".tmp-*"):
        if time.time() - stale.stat().st_mtime > 3600 or _owner_gone(stale):
            shutil.rmtree(stale, ignore_errors=True)


def _match_entries(
    take_dirs: list[Path], root: Path, cfg: dict, on_error: str, progress: bool, skipped: list[dict]
) -> tuple[dict[str, Path], dict[str, dict], dict[str, str], list[tuple[Path, Path]]]:
    """Hash each take into its entry folder under ``root``: ``(entries, infos, status, todo)``, the
    entry of each take, the infos of the up-to-date ones (``"cached"``) and the takes to build
    (``"built"`` or ``"rebuilt"``). A take that cannot be hashed raises, or is appended to
    ``skipped``."""
    infos: dict[str, dict] = {}
    entries: dict[str, Path] = {}
    status: dict[str, str] = {}
    todo: list[tuple[Path, Path]] = []
    for d in tqdm(take_dirs, desc="hashing takes", unit="take", disable=not progress, leave=False):
        try:
            key = take_key(d, cfg)
        except (TakeError, OSError) as e:
            err = PrepareError(f"take {d.name} ({d}): {e}")
            if on_error == "raise":
                raise err from e
            skipped.append({"name": d.name, "error": str(err)})
            continue
        entry = root / f"{d.name}-{key}"
        entries[d.name] = entry
        info = entry_ok(entry, cfg)
        if info is not None:
            infos[d.name] = info
            status[d.name] = "cached"
        else:
            status[d.name] = "rebuilt" if entry.exists() else "built"
            todo.append((d, entry))
    return entries, infos, status, todo


def _build_entries(
    todo: list[tuple[Path, Path]], cfg: dict, workers: int, on_error: str, progress: bool, infos: dict[str, dict]
) -> list[tuple[str, PrepareError]]:
    """Build the entries of ``todo`` (``workers`` processes, a progress bar) into ``infos``; returns
    the takes that failed, ``(name, error)``, when ``on_error`` is ``"skip"`` (else the first failure
    raises)."""
    bar = tqdm(total=len(todo), desc="preparing takes", unit="take", disable=not progress)
    failures: list[tuple[str, PrepareError]] = []
    if workers <= 1:
        for d, entry in todo:
            try:
                infos[d.name] = _build_entry(str(d), str(entry), cfg)
            except PrepareError as e:
                if on_error == "raise":
                    bar.close()
                    raise
                failures.append((d.name, e))
            bar.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futs = {pool.submit(_build_entry, str(d), str(entry), cfg): d for d, entry in todo}
            for fut in as_completed(futs):
                d = futs[fut]
                try:
                    infos[d.name] = fut.result()
                except PrepareError as e:
                    if on_error == "raise":
                        for f in futs:
                            f.cancel()
                        bar.close()
                        raise
                    failures.append((d.name, e))
                bar.update(1)
    bar.close()
    return failures


def _split_takes(
    data_dir: Path, infos: dict[str, dict], entries: dict[str, Path], scfg: dict, n_skipped: int
) -> tuple[list[TakeEntry], dict[str, list[str]]]:
    """``(takes, splits)``: the usable takes in name order, each with its split (by piece, see
    :func:`make_splits`); no usable take, or an empty training split, is an error."""
    kept = [n for n in sorted(infos)]
    if not kept:
        raise PrepareError(f"dataset {data_dir}: no usable takes ({n_skipped} skipped)")
    splits = make_splits([infos[n] for n in kept], scfg["val_fraction"], scfg["test_fraction"], scfg["seed"],
                         scfg["split_file"])
    split_of = {p: s for s in SPLITS for p in splits[s]}
    takes = [
        TakeEntry(
            name=n, performer=infos[n]["performer"], piece=infos[n]["piece"], n_frames=int(infos[n]["n_frames"]),
            split=split_of[infos[n]["piece"]], entry=str(entries[n]), take_dir=infos[n]["take_dir"],
            stamps=infos[n]["stamps"], report=infos[n]["report"],
        )  # fmt: skip
        for n in kept
    ]
    if not any(t.split == "train" for t in takes):
        raise PrepareError(f"dataset {data_dir}: the training split is empty")
    return takes, splits


def _training_stats(data_dir: Path, cache_dir: Path, cfg: dict, takes: list[TakeEntry]) -> Path:
    """The statistics file of the training split's entries (``stats-<hash>.npz``), computed and
    written atomically unless it exists."""
    train = [Path(t.entry) for t in takes if t.split == "train"]
    stats_file = cache_dir / f"stats-{_digest([cfg, [Path(e).name for e in train]])}.npz"
    if not stats_file.is_file():
        st = compute_stats(train, cfg)

        def _write_stats(tmp: str) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, **st)

        _atomic_write_bytes(stats_file, _write_stats)
    return stats_file


def _prune_entries(cache_dir: Path, keep: set[str]) -> None:
    """Remove the entries under ``cache_dir/takes`` that neither ``keep`` nor any manifest in
    ``cache_dir`` names."""
    for other in cache_dir.glob("manifest-*.json"):
        try:
            keep |= {Path(t["entry"]).name for t in json.loads(other.read_text())["takes"]}
        except Exception:
            continue
    for e in (cache_dir / "takes").iterdir():
        if not e.name.startswith(".") and e.name not in keep:
            shutil.rmtree(e, ignore_errors=True)


def _owner_gone(tmp: Path) -> bool:
    """Whether the process that writes a temporary entry (``.tmp-<entry>-<pid>-<random>``) is gone."""
    try:
        pid = int(tmp.name.rsplit("-", 2)[-2])
    except (ValueError, IndexError):
        return True
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def load_manifest(
    data_dir: os.PathLike | str, cache_dir: os.PathLike | str, feature_cfg: dict | None = None,
    split: dict | None = None
) -> Manifest:
    """Read the manifest :func:`prepare` wrote for this (data_dir, config, split), checking that it
    is not stale (same takes, same file sizes and mtimes, every entry complete). Cheap: no hashing.
    Raises :class:`PrepareError` naming the take or file."""
    cfg, scfg = feature_config(feature_cfg), split_config(split)
    path = manifest_path(Path(data_dir), Path(cache_dir), cfg, scfg)
    if not path.is_file():
        raise PrepareError(f"no prepared cache for {data_dir} in {cache_dir} with this config; run "
                           f"violin-prepare (or prepare_data())")
    try:
        man = Manifest.from_json(json.loads(path.read_text()))
    except Exception as e:
        raise PrepareError(f"manifest {path} is unreadable ({e}); run violin-prepare") from e
    try:
        now = {p.name for p in find_takes(data_dir)}
    except TakeError as e:
        raise PrepareError(f"dataset {data_dir}: {e.problem}") from e
    have = {t.name for t in man.takes} | {s["name"] for s in man.skipped}
    if now != have:
        raise PrepareError(f"cache {path} is stale: takes added {sorted(now - have)} / removed "
                           f"{sorted(have - now)}; run violin-prepare")
    for t in man.takes:
        try:
            stamps = file_stamps(Path(t.take_dir))
        except OSError as e:
            raise PrepareError(f"take {t.name}: {e}; run violin-prepare") from e
        if stamps != t.stamps:
            raise PrepareError(f"take {t.name}: files changed since the cache was prepared; run violin-prepare")
        if not (Path(t.entry) / COMPLETE).is_file():
            raise PrepareError(f"take {t.name}: cache entry {t.entry} is incomplete; run violin-prepare")
    if not Path(man.stats_file).is_file():
        raise PrepareError(f"statistics file {man.stats_file} is missing; run violin-prepare")
    return man


def format_report(man: Manifest, status: dict[str, str] | None = None, build_s: float | None = None) -> str:
    status = status or {}
    lines = [f"{'take':<28} {'performer':<10} {'piece':<14} {'split':<5} {'frames':>7} {'filled':>7} {'masked':>7} "
             f"{'notes':>6}  status"]
    for t in man.takes:
        r = t.report
        lines.append(
            f"{t.name:<28} {t.performer:<10} {t.piece:<14} {t.split:<5} {t.n_frames:>7} "
            f"{r.get('filled_frames', 0):>7} {r.get('masked_frames', 0):>7} {r.get('notes', 0):>6}  "
            f"{status.get(t.name, '')}"
        )
    for s in man.skipped:
        lines.append(f"{s['name']:<28} DROPPED: {s['error']}")
    total = sum(t.n_frames for t in man.takes)
    fps = man.feature_cfg["fps"]
    summ = (
        f"{len(man.takes)} takes, {total} frames ({total / fps / 3600:.2f} h), "
        f"{sum(t.report.get('filled_frames', 0) for t in man.takes)} gap frames filled, "
        f"{sum(t.report.get('masked_frames', 0) for t in man.takes)} masked, {len(man.skipped)} dropped; "
        + ", ".join(f"{s}: {len(man.splits[s])} pieces" for s in SPLITS)
    )
    if build_s is not None:
        summ += f"; built in {build_s:.1f} s"
    lines.append(summ)
    return "\n".join(lines)

