"""T's randomised renderings in the prepared cache: for every training take, the log-mel of ``K``
renderings of its score by :func:`violin_lightning.data.randomise.render_randomised`, each under its
own seeded draw of instrument, room, chain, noise and accompaniment.

    <cache_dir>/renderings/<take entry>-<key>/
        mel.npy      [K, F, n_mels] float32  log-mel of each rendering (features.mel_spectrogram)
        draws.json   the K draws (randomise.draw_conditions) and their seeds
        COMPLETE     written last; an entry without it is never read (it is rebuilt)
    <cache_dir>/renderings-<key>.json   the manifest: every training take's entry and its draws

Only the training split is rendered: validation and test keep the take's own audio, so T's
``val/note_f1`` and the tables stay on the same audio as before. The take's files are never changed,
so A's and M's cache entries (keyed by the take's files) are untouched; the draws of each take are in
its rendering entry's ``draws.json`` and in the renderings manifest.

**Seeds.** Rendering ``k`` of take ``name`` uses ``randomise.draw_conditions(training_seed(seed, name,
k))``, a seed below :data:`~violin_lightning.data.randomise.HELD_OUT_SEED`; seeds from it up are never
drawn for training (held-out conditions for measuring).

**Keys.** An entry's key hashes its take entry's name (which hashes the take's files and the feature
config), ``K``, the seed, the draws' version and :data:`~violin_lightning.data.randomise.RANGES`:
changing any of them gives new entries. Entries are written atomically (a temporary folder renamed).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from tqdm import tqdm

from violin_lightning.data import cache as cache_mod
from violin_lightning.data import features
from violin_lightning.data import randomise as rz
from violin_lightning.data.score import Note, Score
from violin_lightning.data.take import Take

COMPLETE = "COMPLETE"
#: Version of how a rendering is made (bump to rebuild every entry). 2: the mains hum integrates its
#: wavering frequency (1 swept it).
RENDER_VERSION = 2


def training_seed(seed: int, take: str, k: int) -> int:
    """The draw seed of rendering ``k`` of take ``take`` under renderings seed ``seed``: a hash below
    :data:`~violin_lightning.data.randomise.HELD_OUT_SEED`."""
    h = hashlib.blake2b(f"{int(seed)}/{take}/{int(k)}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") % rz.HELD_OUT_SEED


def _digest(obj) -> str:
    return hashlib.blake2b(json.dumps(obj, sort_keys=True, default=str).encode(), digest_size=12).hexdigest()


def entry_key(take_entry: str, k: int, seed: int) -> str:
    return _digest([Path(take_entry).name, int(k), int(seed), rz.DRAWS_VERSION, RENDER_VERSION, rz.RANGES])


def take_score(take: Take) -> Score:
    """The take's notes as a :class:`Score`, with its slurs when its metadata lists them (the synthetic
    violinist's takes do)."""
    sc = Score.from_pretty_midi(take.midi, take.name)
    slur = (take.extra or {}).get("slur")
    if isinstance(slur, list) and len(slur) == len(sc.notes):
        sc = Score([Note(n.pitch, n.start, n.end, n.velocity, int(s)) for n, s in zip(sc.notes, slur)], sc.name)
    return sc


def render_take(take: Take, cfg: dict, draws: dict) -> np.ndarray:
    """The log-mel ``[F, n_mels]`` of ``take``'s score rendered under ``draws`` at the feature sample
    rate, on the take's frames."""
    sr = int(cfg["sample_rate"])
    F = take.n_frames
    hop = features.hop_length(sr, cfg["fps"])
    y = rz.render_randomised(take_score(take), sr, draws, n_samples=F * hop)
    return features.mel_spectrogram(
        y, sr, cfg["fps"], n_mels=cfg["n_mels"], target_sr=sr, n_fft=cfg["n_fft"], fmin=cfg["fmin"],
        fmax=cfg["fmax"], n_frames=F,
    )  # fmt: skip


def _build(take_dir: str, name: str, entry: str, cfg: dict, k: int, seed: int) -> dict:
    """Render, compute and atomically write one entry; returns its record. Runs in a worker."""
    t0 = time.perf_counter()
    try:
        take = Take.load(Path(take_dir))
        seeds = [training_seed(seed, name, i) for i in range(k)]
        draws = [rz.draw_conditions(s) for s in seeds]
        mel = np.stack([render_take(take, cfg, d) for d in draws]).astype(np.float32)
    except Exception as e:
        raise cache_mod.PrepareError(f"take {name} ({take_dir}): randomised rendering failed: "
                                     f"{type(e).__name__}: {e}") from e
    if not np.isfinite(mel).all():
        raise cache_mod.PrepareError(f"take {name} ({take_dir}): non-finite values in a randomised rendering's mel")
    out = Path(entry)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{out.name}-{os.getpid()}-", dir=out.parent))
    try:
        np.save(tmp / "mel.npy", mel)
        (tmp / "draws.json").write_text(json.dumps({"take": name, "seeds": seeds, "draws": draws}, indent=1))
        (tmp / COMPLETE).write_text(str(RENDER_VERSION))
        if out.exists():
            shutil.rmtree(out, ignore_errors=True)
        try:
            os.rename(tmp, out)
        except OSError:
            if not (out / COMPLETE).is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"take": name, "entry": str(out), "seconds": time.perf_counter() - t0}


def _entry_ok(entry: Path, n_frames: int, k: int, n_mels: int) -> bool:
    if not (entry / COMPLETE).is_file():
        return False
    try:
        a = np.load(entry / "mel.npy", mmap_mode="r", allow_pickle=False)
        return a.shape == (k, n_frames, n_mels) and a.dtype == np.float32
    except Exception:
        return False


def manifest_path(man: cache_mod.Manifest, k: int, seed: int) -> Path:
    """The renderings manifest of ``man``'s dataset, config and split, ``k`` and ``seed``."""
    base = cache_mod.manifest_path(Path(man.data_dir), Path(man.cache_dir), man.feature_cfg, man.split_cfg)
    return Path(man.cache_dir) / f"renderings-{_digest([base.name, int(k), int(seed)])}.json"


def prepare_renderings(man: cache_mod.Manifest, k: int, seed: int = 0, workers: int = 1, progress: bool = True) -> Path:
    """Build the ``k`` renderings of every training take of ``man`` (up-to-date entries are reused;
    ``workers`` processes, a progress bar) and write the renderings manifest; returns its path."""
    cfg = man.feature_cfg
    root = Path(man.cache_dir) / "renderings"
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(".tmp-*"):
        if time.time() - stale.stat().st_mtime > 3600:
            shutil.rmtree(stale, ignore_errors=True)
    train = man.split_takes("train")
    entries = {t.name: root / f"{Path(t.entry).name}-{entry_key(t.entry, k, seed)}" for t in train}
    todo = [t for t in train if not _entry_ok(entries[t.name], t.n_frames, k, cfg["n_mels"])]
    t0 = time.perf_counter()
    if todo:
        bar = tqdm(total=len(todo), desc=f"rendering takes for T ({k} each)", unit="take", disable=not progress)
        args = [(t.take_dir, t.name, str(entries[t.name]), cfg, int(k), int(seed)) for t in todo]
        if workers <= 1:
            for a in args:
                _build(*a)
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=int(workers)) as pool:
                for fut in as_completed([pool.submit(_build, *a) for a in args]):
                    fut.result()
                    bar.update(1)
        bar.close()
        print(f"rendered {len(todo)} training takes x {k} for T in {time.perf_counter() - t0:.1f} s")
    record = {"k": int(k), "seed": int(seed), "draws_version": rz.DRAWS_VERSION, "render_version": RENDER_VERSION,
              "takes": {}}  # fmt: skip
    for t in train:
        d = json.loads((entries[t.name] / "draws.json").read_text())
        record["takes"][t.name] = {"entry": str(entries[t.name]), "seeds": d["seeds"], "draws": d["draws"]}
    path = manifest_path(man, k, seed)
    cache_mod._atomic_write_bytes(path, lambda tmp: Path(tmp).write_text(json.dumps(record, indent=1)))
    return path


def load_renderings(man: cache_mod.Manifest, k: int, seed: int = 0) -> dict[str, Path]:
    """``{take name: rendering entry}`` of the training takes of ``man``, checked complete and of the
    right shape. Raises :class:`~violin_lightning.errors.PrepareError` naming what is missing."""
    path = manifest_path(man, k, seed)
    if not path.is_file():
        raise cache_mod.PrepareError(f"no randomised renderings ({k} per take, seed {seed}) for {man.data_dir} in "
                                     f"{man.cache_dir}; run prepare_data()")  # fmt: skip
    rec = json.loads(path.read_text())
    out = {}
    for t in man.split_takes("train"):
        r = rec["takes"].get(t.name)
        entry = Path(r["entry"]) if r else None
        if entry is None or entry.name != f"{Path(t.entry).name}-{entry_key(t.entry, k, seed)}" or not _entry_ok(
            entry, t.n_frames, k, man.feature_cfg["n_mels"]
        ):
            raise cache_mod.PrepareError(f"take {t.name}: its randomised renderings are missing or "
                                         f"stale; run prepare_data()")
        out[t.name] = entry
    return out
