"""Data pipeline benchmark: loader throughput, anonymous memory vs dataset size, prepare speed.

    python benchmarks/bench_data.py [--quick] [--out results.json]

(a) throughput: 480-frame windows per second from the training loader (num_workers 0 and 2);
(b) anonymous memory (RssAnon of the loader process plus its workers) while iterating a 1 h and a
    6 h dataset; the cache is written directly (random arrays), the real synthesiser is not needed;
(c) prepare speed as a real-time factor (audio seconds per wall second) with 2 workers.

Each measurement records the CPU share used by other processes on the machine meanwhile and is
repeated (up to 3 times, best kept) when that share exceeds 25 %.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from violin_lightning import skeleton as sk  # noqa: E402
from violin_lightning.data import cache as C  # noqa: E402
from violin_lightning.data.take import TAKE_FILES  # noqa: E402

FPS = 60
TAKE_S = 30.0


def rss_anon_kib(pid: int | None = None) -> int:
    """RssAnon (KiB) of a process from /proc/<pid>/status (anonymous pages only, not file maps)."""
    with open(f"/proc/{pid or 'self'}/status") as f:
        for line in f:
            if line.startswith("RssAnon:"):
                return int(line.split()[1])
    return 0


def tree_anon_kib() -> int:
    me = psutil.Process()
    total = rss_anon_kib(me.pid)
    for c in me.children(recursive=True):
        try:
            total += rss_anon_kib(c.pid)
        except (FileNotFoundError, ProcessLookupError):
            pass
    return total


class OtherCpu:
    """CPU share (0..1 of all cores) used by processes outside our process tree over an interval."""

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.sys0 = psutil.cpu_times()
        self.own0 = self._own()
        return self

    @staticmethod
    def _own() -> float:
        me = psutil.Process()
        tot = sum(me.cpu_times()[:2]) + me.cpu_times().children_user + me.cpu_times().children_system
        for c in me.children(recursive=True):
            try:
                tot += sum(c.cpu_times()[:2])
            except psutil.Error:
                pass
        return tot

    def __exit__(self, *exc):
        wall = time.perf_counter() - self.t0
        s1 = psutil.cpu_times()
        busy = (s1.user + s1.system + getattr(s1, "nice", 0)) - (self.sys0.user + self.sys0.system + getattr(self.sys0,
                "nice", 0))
        own = self._own() - self.own0
        self.share = max(0.0, (busy - own) / (wall * psutil.cpu_count()))
        return False


def fake_dataset(root: Path, hours: float, seed: int = 0) -> tuple[Path, Path]:
    """Write a dataset of 30 s takes straight into a cache (random arrays) plus a manifest.

    Take directories hold placeholder files (the manifest records their stamps); only the cache is
    read by the loader.
    """
    data, cache = root / "data", root / "cache"
    cfg = C.feature_config()
    n_takes = int(round(hours * 3600 / TAKE_S))
    F = int(TAKE_S * FPS)
    rng = np.random.default_rng(seed)
    takes = []
    P = cfg["pitch_max"] - cfg["pitch_min"] + 1
    for i in range(n_takes):
        perf, piece = f"perf{i % 6}", f"piece{i // 6:03d}"
        d = data / f"{perf}_{piece}"
        d.mkdir(parents=True)
        for f in TAKE_FILES:
            (d / f).write_text("{}" if f == "meta.json" else "x")
        e = cache / "takes" / f"{d.name}-bench"
        e.mkdir(parents=True)
        np.save(e / "motion.npy", rng.standard_normal((F, sk.N_ROWS, 3), np.float32))
        np.save(e / "violin.npy", rng.standard_normal((F, 4, 3), np.float32))
        np.save(e / "mel.npy", rng.standard_normal((F, cfg["n_mels"]), np.float32))
        np.save(e / "midi.npy", (rng.random((F, 3, P), np.float32) > 0.97).astype(np.float32))
        np.save(e / "valid.npy", np.ones(F, bool))
        (e / C.COMPLETE).write_text("1")
        takes.append(C.TakeEntry(d.name, perf, piece, F, "", str(e), str(d.resolve()), C.file_stamps(d), {}))
    splits = C.make_splits([{"piece": t.piece, "performer": t.performer, "n_frames": t.n_frames} for t in takes])
    split_of = {p: s for s in C.SPLITS for p in splits[s]}
    for t in takes:
        t.split = split_of[t.piece]
    st = C.compute_stats([Path(t.entry) for t in takes if t.split == "train"][:20], cfg)
    stats_file = cache / "stats-bench.npz"
    np.savez(stats_file, **st)
    scfg = C.split_config()
    man = C.Manifest(str(cache), str(data.resolve()), cfg, scfg, takes, splits, str(stats_file))
    C.manifest_path(data, cache, cfg, scfg).write_text(json.dumps(man.to_json()))
    return data, cache


def _datamodule(data, cache, workers, batch_size):
    from violin_lightning.data.datamodule import ViolinDataModule

    dm = ViolinDataModule(str(data), str(cache), window=480, batch_size=batch_size, train_windows_per_epoch=10**7,
                          num_workers=workers, persistent_workers=workers > 0)  # fmt: skip
    dm.setup("fit")
    return dm


def throughput(data, cache, workers: int, batch_size: int, seconds: float) -> dict:
    import torch

    torch.set_num_threads(1)
    dm = _datamodule(data, cache, workers, batch_size)
    it = iter(dm.train_dataloader())
    for _ in range(3):  # warm up (workers start, first maps)
        next(it)
    n, t0 = 0, time.perf_counter()
    with OtherCpu() as oc:
        while time.perf_counter() - t0 < seconds:
            b = next(it)
            n += b["motion"].shape[0]
    dt = time.perf_counter() - t0
    return {"workers": workers, "batch_size": batch_size, "windows": n, "seconds": dt, "windows_per_s": n / dt,
            "other_cpu_share": oc.share}


def memory(data, cache, workers: int, batch_size: int, n_batches: int) -> dict:
    import torch

    torch.set_num_threads(1)
    base = rss_anon_kib()
    dm = _datamodule(data, cache, workers, batch_size)
    after_setup = rss_anon_kib()
    it = iter(dm.train_dataloader())
    samples = []
    with OtherCpu() as oc:
        for i in range(n_batches):
            b = next(it)
            del b
            if i % 10 == 9:
                samples.append(tree_anon_kib())
    del it
    trimmed = None
    try:  # what is live, without freed heap memory glibc keeps for reuse
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
        trimmed = rss_anon_kib() / 1024
    except OSError:
        pass
    return {
        "workers": workers, "takes": len(dm.take_names),
        "hours": sum(t.n_frames for t in dm.manifest.takes) / FPS / 3600,
        "rss_anon_before_setup_mib": base / 1024, "rss_anon_after_setup_mib": after_setup / 1024,
        "rss_anon_iter_max_mib": max(samples) / 1024, "rss_anon_iter_last_mib": samples[-1] / 1024,
        "rss_anon_main_after_malloc_trim_mib": trimmed,
        "other_cpu_share": oc.share,
    }  # fmt: skip


def _child(q, fn, args):
    q.put(fn(*args))


def _in_subprocess(fn, *args):
    """Run ``fn(*args)`` in a fresh, non-daemonic process (clean memory; it may start loader
    workers) and return its result."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q, fn, args))
    p.start()
    r = q.get()
    p.join()
    return r


def prepare_speed(root: Path, n_takes: int, workers: int) -> dict:
    from tests._takes import make_take

    data = root / "prep_data"
    for i in range(n_takes):
        make_take(int(TAKE_S * FPS), performer=f"p{i % 3}", piece=f"q{i // 3}", seed=i).save(data / f"t{i:03d}")
    audio_s = n_takes * TAKE_S
    best = None
    for _ in range(3):
        shutil.rmtree(root / "prep_cache", ignore_errors=True)
        t0 = time.perf_counter()
        with OtherCpu() as oc:
            C.prepare(data, root / "prep_cache", workers=workers, progress=False, report=False)
        dt = time.perf_counter() - t0
        r = {"takes": n_takes, "audio_s": audio_s, "workers": workers, "seconds": dt, "rtf": audio_s / dt,
             "other_cpu_share": oc.share}
        if best is None or r["rtf"] > best["rtf"]:
            best = r
        if oc.share < 0.25:
            break
    return best


def repeat(fn, *args, tries=3):
    best = None
    for _ in range(tries):
        r = fn(*args)
        key = r.get("windows_per_s", -r.get("rss_anon_iter_max_mib", 0))
        if best is None or key > best.get("windows_per_s", -best.get("rss_anon_iter_max_mib", 0)):
            best = r
        if r["other_cpu_share"] < 0.25:
            break
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller datasets and shorter runs")
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=5.0, help="throughput measuring time per setting")
    ap.add_argument("--work-dir", default=None, help="scratch directory (default: a temp dir, removed)")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    root = Path(a.work_dir or tempfile.mkdtemp(prefix="bench_data_"))
    hours = (0.25, 1.5) if a.quick else (1.0, 6.0)
    res: dict = {"machine": {"cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]}}
    try:
        dsets = {}
        for h in hours:
            t0 = time.perf_counter()
            dsets[h] = fake_dataset(root / f"h{h}", h)
            print(f"wrote a {h} h cache in {time.perf_counter() - t0:.1f} s", flush=True)
        big = dsets[hours[1]]
        res["throughput"] = [repeat(_in_subprocess, throughput, *big, w, a.batch_size, a.seconds) for w in (0, 2)]
        for r in res["throughput"]:
            print(f"(a) throughput, workers={r['workers']}: {r['windows_per_s']:.0f} windows/s "
                  f"(batch {r['batch_size']}, other CPU {r['other_cpu_share']:.0%})", flush=True)  # fmt: skip
        n_batches = 100 if a.quick else 300
        res["memory"] = []
        for w in (0, 2):
            for h in hours:
                r = repeat(_in_subprocess, memory, *dsets[h], w, a.batch_size, n_batches)
                res["memory"].append(r)
                print(f"(b) memory, workers={w}, {r['hours']:.2f} h ({r['takes']} takes): RssAnon after setup "
                      f"{r['rss_anon_after_setup_mib']:.0f} MiB, max while iterating "
                      f"{r['rss_anon_iter_max_mib']:.0f} MiB "
                      f"(main + workers), main after malloc_trim {r['rss_anon_main_after_malloc_trim_mib']:.0f} MiB "
                      f"(other CPU {r['other_cpu_share']:.0%})", flush=True)  # fmt: skip
        r = prepare_speed(root, 6 if a.quick else 20, 2)
        res["prepare"] = r
        print(f"(c) prepare: {r['audio_s']:.0f} s of audio in {r['seconds']:.1f} s with {r['workers']} workers = "
              f"{r['rtf']:.0f}x real time (other CPU {r['other_cpu_share']:.0%})", flush=True)  # fmt: skip
    finally:
        if a.work_dir is None:
            shutil.rmtree(root, ignore_errors=True)
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
