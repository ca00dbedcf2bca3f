"""ViolinDataModule: prepared takes -> windows of motion, prev frames, mel, MIDI rolls.

A batch is a dict (float tensors float32)::

    motion    [B, F, 77, 3]  violin-local, metres, NOT normalised (padding: the last frame held)
    prev      [B, 4, 77, 3]  the n_prev frames before the window (zeros before the take's start)
    prev_mask [B, 4] bool    False before the take's start and on invalid (unfilled-gap) frames
    mel       [B, F, 128]    log-mel, NOT normalised (padding: the log-mel of silence)
    midi      [B, F, 3, P]   rolls (padding: zeros)
    performer [B] long       index into ``datamodule.performers``
    mask      [B, F] bool    False on padding and unfilled gaps
    take      [B] long       index into ``datamodule.take_names``
    index     [B] long       the window's index in its split (validation/test: ``dataset(split)[index]``;
                             training: the global sample number ``g`` below); seeds per-window noise
    start     [B] long       the window's first frame in its take
    guide     [B, F, 18]     the guide planned from the take's own MIDI (training M with a guide)
    guide_points [B, F, 2, 3] its stop point and bow contact point (the contact losses)

**Windows.** Validation/test windows start at ``0, hop, 2*hop, ...`` while the start is inside the
take; the last partial window is padded. Training windows start anywhere a full window fits (a
take shorter than the window gives one padded window at 0). A window whose unfilled-gap frames
exceed ``max_masked_fraction`` of its real (non-padding) frames is dropped.

**The global batch.** ``batch_size`` is the global batch: the samples of one optimizer step over
all ranks and gradient-accumulation micro-batches. Each rank's loader yields micro-batches of
``batch_size / (world_size * accumulate_grad_batches)`` samples (``local_batch_size``); a batch size
that does not divide is an :class:`~violin_lightning.errors.InputError` naming the numbers. The
paper's 260 is 260 on any number of devices. With one process and no accumulation the loader
yields whole batches, as before.

**Deterministic training samples.** The training set is a map-style dataset indexed by a global
sample number ``g = b * batch_size + j`` (global training batch ``b``, position ``j`` in the global
batch). Item ``g`` is ``(take, offset)`` drawn by a counter-based hash (splitmix64) of
``(seed, 0, b, j)`` -- never by worker RNG state or the rank -- so it does not depend on workers,
epochs, restarts, the number of ranks or the accumulation. Micro-batch ``k`` of global batch ``b`` on
rank ``r`` holds the positions ``j = k * world_size * local + r * local + i`` (``i < local``): the ranks
and micro-batches share out one global batch, and together they see exactly the samples one process
sees at the same global batch. The sampler (:class:`TrainSampler`) yields the ``g`` of this rank's
micro-batches from the current position to the end of the current virtual epoch
(``train_windows_per_epoch // batch_size`` global batches). The current position, in micro-batches, is

* under a Trainer: ``trainer.global_step * trainer.accumulate_grad_batches``, read when the
  loader is iterated, so a run resumed from a mid-epoch checkpoint (Lightning restores
  ``global_step``) continues with exactly the batches an uninterrupted run would have seen;
* without a Trainer: the counter advanced as batches are yielded, or set by :meth:`set_step`.

:meth:`ViolinDataModule.state_dict` (saved by Lightning in every checkpoint) holds the seed, the
batch size, the virtual epoch length and the current position (``global_batch``, in micro-batches);
:meth:`load_state_dict` restores the counter and refuses a checkpoint whose seed/batch size/epoch
length differ, since the same step would then draw other windows.

**DDP.** ``prepare_data`` (one process per node) synthesises the dataset if configured and none
exists, then builds the cache. ``setup`` (every rank) only reads the manifest and memory-maps
arrays. The training sampler subclasses ``DistributedSampler`` so Lightning leaves it alone; each
rank takes its share of every global batch (above). Validation and test are sharded by whole
batches: the split's windows are batched as one process batches them (``eval_batch_size``, in order)
and rank ``r`` takes the batches ``r, r + world_size, ...`` (:class:`EvalShardSampler`, also a
``DistributedSampler``), so every window is evaluated exactly once, in the same batch as in one
process; the metrics' sum states reduce over the ranks (:meth:`ViolinDataModule.shard_loader`, also
``violin-evaluate``'s loader of its first ``n_windows``). A split with fewer batches than ranks is an
:class:`~violin_lightning.errors.InputError` (a rank without a batch would skip the epoch's end and
the syncs the others wait in). Lightning's ``limit_val_batches`` and
``limit_test_batches`` count each rank's batches. :meth:`ViolinDataModule.whole_batch_dataloader`
yields whole global batches on every rank (statistics estimated at fit start).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from violin_lightning import skeleton as sk
from violin_lightning.data import cache as cache_mod
from violin_lightning.data.features import SILENCE_LOG_MEL
from violin_lightning.errors import InputError
from violin_lightning.seeding import counter_hash


def _max_open_entries() -> int:
    """How many cache entries (5 open files each) a process may keep mapped: the soft file limit
    is raised to the hard limit where allowed, 512 descriptors are left for everything else."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        want = hard if hard != resource.RLIM_INFINITY else max(soft, 65536)
        if soft != resource.RLIM_INFINITY and soft < want:
            try:
                resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
                soft = want
            except (ValueError, OSError):
                pass
        if soft == resource.RLIM_INFINITY:
            soft = 65536
    except ImportError:  # not POSIX
        soft = 2048
    return max(16, (int(soft) - 512) // len(cache_mod.ARRAYS))


class _Store:
    """Lazily memory-mapped cache entries, at most ``max_open`` at a time (LRU), per process.

    Re-opening an evicted entry costs about 0.1-0.7 ms, so by default as many entries stay open as
    the file-descriptor limit allows (:func:`_max_open_entries`)."""

    def __init__(self, entries: list[str], names: list[str], cfg: dict, max_open: int | None = None) -> None:
        self.entries, self.names, self.cfg = entries, names, cfg
        self.max_open = int(max_open) if max_open else _max_open_entries()
        self._open: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    def get(self, t: int) -> dict[str, np.ndarray]:
        a = self._open.get(t)
        if a is None:
            a = cache_mod.open_entry(Path(self.entries[t]), self.cfg, self.names[t])
            self._open[t] = a
            if len(self._open) > self.max_open:
                self._open.popitem(last=False)
        else:
            self._open.move_to_end(t)
        return a

    def __getstate__(self) -> dict:  # never pickle memory maps (they would be copied into RAM)
        d = dict(self.__dict__)
        d["_open"] = OrderedDict()
        return d


def _window(store: _Store, t: int, start: int, window: int, n_prev: int, n_frames: int) -> dict[str, np.ndarray]:
    a = store.get(t)
    end = min(start + window, n_frames)
    n = end - start
    motion = np.empty((window, sk.N_ROWS, 3), np.float32)
    motion[:n] = a["motion"][start:end]
    if n < window:
        motion[n:] = motion[n - 1]
    mel = np.empty((window, a["mel"].shape[1]), np.float32)
    mel[:n] = a["mel"][start:end]
    mel[n:] = SILENCE_LOG_MEL
    midi = np.zeros((window, *a["midi"].shape[1:]), np.float32)
    midi[:n] = a["midi"][start:end]
    mask = np.zeros(window, bool)
    mask[:n] = a["valid"][start:end]
    guide = np.zeros((window, a["guide"].shape[1]), np.float32)
    guide[:n] = a["guide"][start:end]
    points = np.zeros((window, 2, 3), np.float32)
    points[:n] = a["guide_points"][start:end]
    prev = np.zeros((n_prev, sk.N_ROWS, 3), np.float32)
    prev_mask = np.zeros(n_prev, bool)
    p0 = max(0, start - n_prev)
    k = start - p0
    if k:
        prev[n_prev - k :] = a["motion"][p0:start]
        prev_mask[n_prev - k :] = a["valid"][p0:start]
    return {"motion": motion, "prev": prev, "prev_mask": prev_mask, "mel": mel, "midi": midi, "mask": mask,
            "guide": guide, "guide_points": points}


def _to_item(w: dict[str, np.ndarray], performer: int, take: int, index: int, start: int) -> dict[str, torch.Tensor]:
    out = {k: torch.from_numpy(v) for k, v in w.items()}
    for k, v in (("performer", performer), ("take", take), ("index", index), ("start", start)):
        out[k] = torch.tensor(v, dtype=torch.long)
    return out


def allowed_starts(valid: np.ndarray, window: int, max_masked_fraction: float, hop: int | None = None) -> np.ndarray:
    """Boolean ``[n_starts]``: which window starts are kept.

    ``hop`` None (training): starts ``0 .. max(F - window, 0)``. Otherwise starts
    ``0, hop, 2 hop, ... < F`` (the last window may be partial). A start is kept when the invalid
    frames are at most ``max_masked_fraction`` of the window's real frames.
    """
    F = valid.shape[0]
    bad = np.concatenate([[0], np.cumsum(~np.asarray(valid, bool))])
    starts = np.arange(0, max(F - window, 0) + 1) if hop is None else np.arange(0, F, hop)
    ends = np.minimum(starts + window, F)
    frac = (bad[ends] - bad[starts]) / (ends - starts)
    return frac <= max_masked_fraction + 1e-12


class TrainWindows(Dataset):
    """Map-style training windows; item ``g`` (a global sample number) is a pure function of
    ``(seed, g // batch_size, g % batch_size)`` (``batch_size`` the global batch), the same on every
    rank. ``len`` is the virtual epoch length."""

    def __init__(self, store, takes, perf_idx, take_idx, intervals, window, n_prev, batch_size, length, seed,
                 renderings=None, plain_share: float = 1.0):  # fmt: skip
        self.store, self.window, self.n_prev = store, window, n_prev
        #: per local take: the path of its randomised renderings' mel ``[K, F, n_mels]`` (or None)
        self.renderings = renderings
        self.plain_share = float(plain_share)
        self._rendering_maps: dict[int, np.ndarray] = {}
        self.n_frames = np.asarray([t.n_frames for t in takes], np.int64)
        self.perf_idx, self.take_idx = perf_idx, take_idx
        # intervals of allowed starts: (local take, first start, count), cumulative counts
        self.iv_take, self.iv_start, cnt = (np.asarray(x, np.int64) for x in intervals)
        if cnt.sum() == 0:
            raise cache_mod.PrepareError("no training window survives the masked-fraction filter")
        self.cum = np.concatenate([[0], np.cumsum(cnt)])
        self.batch_size, self.length, self.seed = batch_size, length, seed

    @property
    def n_windows(self) -> int:
        """Distinct training window starts available."""
        return int(self.cum[-1])

    def __len__(self) -> int:
        return self.length

    def locate(self, g: int) -> tuple[int, int]:
        """``(take index into take_names, start frame)`` of global sample ``g``."""
        t, s = self._locate(g)
        return int(self.take_idx[t]), s

    def _locate(self, g: int) -> tuple[int, int]:
        b, j = divmod(int(g), self.batch_size)
        # The 0 is where the rank used to be: rank 0's stream is the one every rank now shares out.
        u = counter_hash(self.seed, 0, b, j) % int(self.cum[-1])
        i = int(np.searchsorted(self.cum, u, side="right")) - 1
        return int(self.iv_take[i]), int(self.iv_start[i] + (u - self.cum[i]))

    def rendering(self, g: int) -> int:
        """Which audio global sample ``g`` hears: -1 the take's own, else that randomised rendering
        (a counter-based hash of ``(seed, 1, b, j)``: the take's own with probability ``plain_share``)."""
        if not self.renderings:
            return -1
        b, j = divmod(int(g), self.batch_size)
        h = counter_hash(self.seed, 1, b, j)
        if (h >> 11) / float(1 << 53) < self.plain_share:
            return -1
        t, _ = self._locate(g)
        if self.renderings[t] is None:
            return -1
        return int(counter_hash(self.seed, 2, b, j) % self._rendering_map(t).shape[0])

    def _rendering_map(self, t: int) -> np.ndarray:
        a = self._rendering_maps.get(t)
        if a is None:
            a = self._rendering_maps[t] = np.load(self.renderings[t], mmap_mode="r", allow_pickle=False)
        return a

    def __getitem__(self, g: int) -> dict[str, torch.Tensor]:
        t, s = self._locate(g)
        w = _window(self.store, t, s, self.window, self.n_prev, int(self.n_frames[t]))
        r = self.rendering(g)
        if r >= 0:
            mel = self._rendering_map(t)[r]
            n = min(self.window, int(self.n_frames[t]) - s)
            w["mel"][:n] = mel[s : s + n]
        return _to_item(w, int(self.perf_idx[t]), int(self.take_idx[t]), int(g), s)

    def __getstate__(self) -> dict:  # never pickle memory maps
        d = dict(self.__dict__)
        d["_rendering_maps"] = {}
        return d


class EvalWindows(Dataset):
    """Deterministic windows ``(take, start)`` for validation/test."""

    def __init__(self, store, takes, perf_idx, take_idx, starts, window, n_prev):
        self.store, self.window, self.n_prev = store, window, n_prev
        self.n_frames = np.asarray([t.n_frames for t in takes], np.int64)
        self.perf_idx, self.take_idx = perf_idx, take_idx
        self.items = np.asarray(starts, np.int64).reshape(-1, 2)  # (local take, start)

    def __len__(self) -> int:
        return int(self.items.shape[0])

    def locate(self, i: int) -> tuple[int, int]:
        t, s = self.items[i]
        return int(self.take_idx[t]), int(s)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        t, s = (int(v) for v in self.items[i])
        w = _window(self.store, t, s, self.window, self.n_prev, int(self.n_frames[t]))
        return _to_item(w, int(self.perf_idx[t]), int(self.take_idx[t]), int(i), s)


class Partition:
    """How a global batch is shared out: ``world_size`` ranks (this one ``rank``) times
    ``accumulate`` micro-batches of ``local`` samples each."""

    def __init__(self, batch_size: int, world_size: int = 1, rank: int = 0, accumulate: int = 1) -> None:
        self.batch_size, self.world_size, self.rank, self.accumulate = (
            int(batch_size), int(world_size), int(rank), int(accumulate),
        )  # fmt: skip
        parts = self.world_size * self.accumulate
        if parts < 1 or self.batch_size % parts:
            raise InputError(
                f"data.batch_size={self.batch_size} is the global batch and must divide over the ranks and "
                f"the gradient accumulation: world size {self.world_size} (trainer.devices x trainer.num_nodes) "
                f"x trainer.accumulate_grad_batches={self.accumulate} = {parts} does not divide it"
            )
        self.local = self.batch_size // parts

    def first_sample(self, micro_batch: int) -> int:
        """The global sample number of this rank's first sample in ``micro_batch`` (micro-batches
        count ``global_step * accumulate + k``)."""
        b, k = divmod(int(micro_batch), self.accumulate)
        return b * self.batch_size + (k * self.world_size + self.rank) * self.local


class TrainSampler(DistributedSampler):
    """Yields this rank's global sample numbers, micro-batch by micro-batch, from the current position
    to the end of the current virtual epoch. A ``DistributedSampler`` so that Lightning does not wrap
    it (each rank already takes its own share of every global batch)."""

    def __init__(self, dataset: TrainWindows, partition: Partition, batches_per_epoch: int, position_fn,
                 start: int = 0) -> None:
        super().__init__(dataset, num_replicas=1, rank=0, shuffle=False, drop_last=True)
        self.partition, self.position_fn = partition, position_fn
        #: micro-batches per virtual epoch (global batches x accumulation)
        self.micro_per_epoch = int(batches_per_epoch) * partition.accumulate
        self.next_batch = int(start)

    def __iter__(self):
        pos = self.position_fn()
        m0 = self.next_batch if pos is None else int(pos)
        end = (m0 // self.micro_per_epoch + 1) * self.micro_per_epoch
        n = self.partition.local
        for m in range(m0, end):
            self.next_batch = m + 1
            g0 = self.partition.first_sample(m)
            yield from range(g0, g0 + n)

    def __len__(self) -> int:
        return self.micro_per_epoch * self.partition.local


class EvalShardSampler(DistributedSampler):
    """Rank ``rank``'s share of an evaluation split: the windows of the batches ``rank, rank + world_size,
    ...`` of the split batched in order by ``batch_size``. A loader with the same ``batch_size`` (and
    ``drop_last=False``) then yields exactly those batches: only the split's last batch may be short,
    and it is the last one of its rank."""

    def __init__(self, dataset: Dataset, batch_size: int, world_size: int = 1, rank: int = 0) -> None:
        super().__init__(dataset, num_replicas=max(1, int(world_size)), rank=int(rank), shuffle=False, drop_last=False)
        self.eval_batch_size, self.world_size, self.shard = int(batch_size), max(1, int(world_size)), int(rank)

    def _indices(self) -> list[int]:
        n, bs = len(self.dataset), self.eval_batch_size
        out: list[int] = []
        for start in range(self.shard * bs, n, self.world_size * bs):
            out.extend(range(start, min(start + bs, n)))
        return out

    def __iter__(self):
        return iter(self._indices())

    def __len__(self) -> int:
        return len(self._indices())


class TrainLoader(DataLoader):
    """The training DataLoader; stateful so that Lightning records its position in the loop state.

    Restoring needs nothing from this state: the sampler reads the restored ``trainer.global_step``
    when it is iterated. ``load_state_dict`` keeps the saved value for inspection only.
    """

    def state_dict(self) -> dict:
        return {"global_batch": int(self.sampler.next_batch)}

    def load_state_dict(self, state: dict) -> None:
        self.loaded_state = dict(state)


class ViolinDataModule(L.LightningDataModule):
    """Windows of prepared takes for A and M (see the module docstring for the batch and the rules).

    Frame counts (``window``, ``hop``, ``n_prev``, ``max_gap_frames``) are motion frames at ``fps``.
    ``synthesize``: keyword arguments of ``violin_lightning.data.synthetic.make_dataset``; when
    given, ``source="synthetic"`` and ``data_dir`` holds no takes, ``prepare_data`` creates that
    dataset first. ``source="takes"`` (``data=takes``): recorded takes, never synthesised; a data
    folder without takes is an error naming it.
    ``performers``: the performer list (index = one-hot position); default the sorted set in the
    data. ``split_file`` overrides the seeded split by piece.
    ``batch_size``: the global batch (over ranks and gradient accumulation, see the module docstring);
    ``eval_batch_size`` (default ``batch_size``): the batches validation and test are cut into, each
    evaluated whole on one rank.
    """

    def __init__(
        self, data_dir: str, cache_dir: str | None = None, window: int = 480, hop: int | None = None,
        train_windows_per_epoch: int = 10_000, batch_size: int = 32, eval_batch_size: int | None = None,
        num_workers: int = 0, pin_memory: bool = False, persistent_workers: bool = False, fps: int = 60,
        sample_rate: int = 24000, n_mels: int = 128, n_fft: int | None = None, fmin: float = 30.0,
        fmax: float | None = None, pitch_min: int = 55, pitch_max: int = 102, n_prev: int = 4,
        max_gap_frames: int = 15, max_masked_fraction: float = 0.2, val_fraction: float = 0.15,
        test_fraction: float = 0.15, split_file: str | None = None, seed: int = 0,
        performers: list[str] | None = None, synthesize: dict | None = None, source: str = "synthetic",
        prepare_workers: int = 1, on_error: str = "raise", renderings: int = 0, renderings_seed: int = 0,
        plain_share: float = 0.25,
    ) -> None:  # fmt: skip
        super().__init__()
        # Plain containers (Hydra passes DictConfig/ListConfig), so that checkpoints stay loadable
        # with torch.load(weights_only=True).
        synthesize = _plain(synthesize)
        performers = _plain(performers)
        # Stored in every checkpoint (datamodule_hyper_parameters): generation recomputes the mel
        # exactly as training did without the dataset.
        self.save_hyperparameters(logger=False)
        if window < 1 or n_prev < 0 or batch_size < 1:
            raise ValueError(f"window ({window}) and batch_size ({batch_size}) must be >= 1, n_prev ({n_prev}) >= 0")
        if not 0 <= max_masked_fraction <= 1:
            raise ValueError(f"max_masked_fraction must be in [0, 1], got {max_masked_fraction}")
        self.data_dir = Path(data_dir)
        self.cache_dir = Path(cache_dir) if cache_dir else self.data_dir / ".cache"
        self.window, self.hop = int(window), int(hop) if hop else int(window)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size or batch_size)
        self.batches_per_epoch = max(1, int(train_windows_per_epoch) // self.batch_size)
        self.num_workers, self.pin_memory = int(num_workers), bool(pin_memory)
        self.persistent_workers = bool(persistent_workers) and self.num_workers > 0
        self.fps, self.pitch_min, self.pitch_max, self.n_prev = int(fps), int(pitch_min), int(pitch_max), int(n_prev)
        self.max_masked_fraction = float(max_masked_fraction)
        self.seed = int(seed)
        self.performers_cfg = list(performers) if performers else None
        self._performers: list[str] | None = self.performers_cfg
        if source not in ("synthetic", "takes"):
            raise ValueError(f"source must be 'synthetic' or 'takes', got {source!r}")
        self.source = source
        # Recorded takes are never synthesised, whatever an experiment sets under data.synthesize.
        self.synthesize = dict(synthesize) if synthesize and source == "synthetic" else None
        self.prepare_workers, self.on_error = int(prepare_workers), on_error
        if int(renderings) < 0 or not 0 <= float(plain_share) <= 1:
            raise InputError(f"data.renderings must be >= 0 (got {renderings}) and data.plain_share in [0, "
                             f"1] (got {plain_share})")
        # T's randomised renderings (data/renderings.py): K per training take; 0 for A and M
        self.renderings, self.renderings_seed = int(renderings), int(renderings_seed)
        self.plain_share = float(plain_share) if self.renderings else 1.0
        self.feature_cfg = cache_mod.feature_config(
            {"fps": fps, "sample_rate": sample_rate, "n_mels": n_mels, "n_fft": n_fft, "fmin": fmin, "fmax": fmax,
             "pitch_min": pitch_min, "pitch_max": pitch_max, "max_gap_frames": max_gap_frames}
        )  # fmt: skip
        self.split_cfg = cache_mod.split_config(
            {"val_fraction": val_fraction, "test_fraction": test_fraction, "seed": seed, "split_file": split_file}
        )
        self.manifest: cache_mod.Manifest | None = None
        self._next_batch = 0  # global training batch, without a trainer
        self._train_sampler: TrainSampler | None = None
        self._datasets: dict[str, Dataset] = {}

    # --- Lightning hooks -------------------------------------------------------------------

    def prepare_data(self) -> None:
        """One process per node: synthesise the dataset if configured and missing, build the cache."""
        if self.synthesize is not None and not self.has_takes():
            from violin_lightning.data import synthetic

            kw = dict(self.synthesize)
            kw.setdefault("fps", self.fps)
            kw.setdefault("sample_rate", self.feature_cfg["sample_rate"])
            synthetic.make_dataset(self.data_dir, **kw)
        man = cache_mod.prepare(
            self.data_dir, self.cache_dir, self.feature_cfg, workers=self.prepare_workers, split=self.split_cfg,
            on_error=self.on_error,
        )  # fmt: skip
        if self.renderings:
            from violin_lightning.data.renderings import prepare_renderings

            prepare_renderings(man, self.renderings, self.renderings_seed, workers=self.prepare_workers)

    def setup(self, stage: str | None = None) -> None:
        """Every rank: read the manifest, map performers, build windows (no feature computation). Under a
        Trainer, first checks that the global batch divides over its ranks and accumulation."""
        if self.trainer is not None and stage in ("fit", None):
            self.partition()
        if self.manifest is not None:
            return
        man = cache_mod.load_manifest(self.data_dir, self.cache_dir, self.feature_cfg, self.split_cfg)
        takes = man.takes
        if self.performers_cfg is not None:
            self._performers = list(self.performers_cfg)
            known = set(self._performers)
            for t in takes:
                if t.performer not in known:
                    raise ValueError(f"take {t.name}: unknown performer {t.performer!r} (configured "
                                     f"performers: {self.performers})")
        else:
            self._performers = sorted({t.performer for t in takes})
        pidx = {p: i for i, p in enumerate(self.performers)}
        self.take_names = [t.name for t in takes]
        self._take_entries = takes
        self.store = _Store([t.entry for t in takes], self.take_names, man.feature_cfg)
        self.perf_idx = np.asarray([pidx[t.performer] for t in takes], np.int64)
        self.take_idx = np.arange(len(takes), dtype=np.int64)
        self.dropped_windows: dict[str, int] = {}
        ivs: tuple[list, list, list] = ([], [], [])
        evals: dict[str, list] = {"val": [], "test": []}
        dropped = {"train": 0, "val": 0, "test": 0}
        for i, t in enumerate(takes):
            valid = np.load(Path(t.entry) / "valid.npy", mmap_mode="r")
            if t.split == "train":
                ok = allowed_starts(valid, self.window, self.max_masked_fraction)
                dropped["train"] += int((~ok).sum())
                for s, e in cache_mod._runs(ok):
                    ivs[0].append(i)
                    ivs[1].append(s)
                    ivs[2].append(e - s)
            else:
                ok = allowed_starts(valid, self.window, self.max_masked_fraction, hop=self.hop)
                dropped[t.split] += int((~ok).sum())
                evals[t.split] += [(i, s) for s in (np.flatnonzero(ok) * self.hop).tolist()]
            del valid
        self.dropped_windows = dropped
        self.manifest = man
        rendered = None
        if self.renderings:
            from violin_lightning.data.renderings import load_renderings

            found = load_renderings(man, self.renderings, self.renderings_seed)
            rendered = [str(found[t.name] / "mel.npy") if t.name in found else None for t in takes]
        if any(t.split == "train" for t in takes):
            self._datasets["train"] = TrainWindows(
                self.store, takes, self.perf_idx, self.take_idx, ivs, self.window, self.n_prev,
                self.batch_size, self.batches_per_epoch * self.batch_size, self.seed, rendered, self.plain_share,
            )  # fmt: skip
        for s in ("val", "test"):
            self._datasets[s] = EvalWindows(self.store, takes, self.perf_idx, self.take_idx, evals[s], self.window,
                                            self.n_prev)

    def _trainer_position(self) -> int | None:
        """The micro-batch a Trainer is at: ``global_step * accumulate_grad_batches`` (None without a
        Trainer)."""
        tr = self.trainer
        if tr is None:
            return None
        return int(tr.global_step) * int(getattr(tr, "accumulate_grad_batches", 1) or 1)

    def partition(self) -> Partition:
        """How the global batch is shared out under the current Trainer (world size, rank,
        ``accumulate_grad_batches``); one process and no accumulation without a Trainer. Raises
        :class:`~violin_lightning.errors.InputError` when ``batch_size`` does not divide."""
        tr = self.trainer
        if tr is None:
            return Partition(self.batch_size)
        acc = int(getattr(tr, "accumulate_grad_batches", 1) or 1)
        return Partition(self.batch_size, int(tr.world_size), int(tr.global_rank), acc)

    @property
    def local_batch_size(self) -> int:
        """Samples per rank and micro-batch: ``batch_size / (world_size * accumulate_grad_batches)``."""
        return self.partition().local

    def train_dataloader(self) -> DataLoader:
        """This rank's micro-batches of the global batches (see the module docstring)."""
        ds = self._dataset("train")
        part = self.partition()
        start = self._current_batch()  # without a trainer: continue where the last loader stopped
        self._train_sampler = TrainSampler(ds, part, self.batches_per_epoch, self._trainer_position, start)
        return TrainLoader(
            ds, batch_size=part.local, sampler=self._train_sampler, drop_last=True, num_workers=self.num_workers,
            pin_memory=self.pin_memory, persistent_workers=self.persistent_workers,
        )  # fmt: skip

    def whole_batch_dataloader(self) -> DataLoader:
        """Whole global batches (``batch_size`` samples) from the current position, the same on every
        rank: what one process trains on. For statistics estimated at fit start, so that every rank
        estimates the same numbers as one process does. Without workers."""
        ds = self._dataset("train")
        sampler = TrainSampler(ds, Partition(self.batch_size), self.batches_per_epoch, self._global_position,
                               self._current_batch())  # fmt: skip
        return DataLoader(ds, batch_size=self.batch_size, sampler=sampler, drop_last=True)

    def _global_position(self) -> int | None:
        pos = self._trainer_position()
        return None if pos is None else pos // int(getattr(self.trainer, "accumulate_grad_batches", 1) or 1)

    def _eval_loader(self, split: str) -> DataLoader:
        """This rank's shard of the split under the current Trainer (:meth:`shard_loader`)."""
        return self.shard_loader(self._dataset(split), self.trainer, f"the {split} split")

    def shard_loader(self, ds: Dataset, trainer=None, what: str = "the split") -> DataLoader:
        """A rank's loader of the evaluation windows ``ds``: ``ds`` cut in order into batches of
        ``eval_batch_size``, and rank ``trainer.global_rank`` of ``trainer.world_size`` takes the batches
        ``rank, rank + world_size, ...`` (:class:`EvalShardSampler`); one process (``trainer`` None or of
        world size 1) takes them all. Raises :class:`~violin_lightning.errors.InputError` when ``ds`` (named
        ``what`` in the message) has fewer batches than there are ranks."""
        world, rank = (1, 0) if trainer is None else (int(trainer.world_size), int(trainer.global_rank))
        n_batches = -(-len(ds) // self.eval_batch_size)
        if 0 < n_batches < world:  # a rank without a batch would skip the epoch's end and its syncs
            fix = (f"set data.eval_batch_size to at most {len(ds) // world}" if len(ds) >= world
                   else f"there are fewer windows than ranks: use at most {len(ds)} ranks")  # fmt: skip
            raise InputError(
                f"{what} has {len(ds)} windows, {n_batches} batch(es) of data.eval_batch_size="
                f"{self.eval_batch_size}, fewer than the {world} ranks that share them out; {fix}"
            )
        return DataLoader(
            ds, batch_size=self.eval_batch_size, sampler=EvalShardSampler(ds, self.eval_batch_size, world, rank),
            drop_last=False, num_workers=self.num_workers, pin_memory=self.pin_memory,
            persistent_workers=self.persistent_workers,
        )  # fmt: skip

    def val_dataloader(self) -> DataLoader:
        return self._eval_loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._eval_loader("test")

    # --- resumable sampling ---------------------------------------------------------------

    def set_step(self, global_batch: int) -> None:
        """Without a Trainer: the next training iterator starts at this global batch (under a
        Trainer the position is always ``trainer.global_step * accumulate_grad_batches``
        micro-batches)."""
        self._next_batch = int(global_batch)
        if self._train_sampler is not None:
            self._train_sampler.next_batch = self._next_batch

    def _current_batch(self) -> int:
        """Under a Trainer its position; otherwise the batches the sampler has handed out (with
        workers this includes prefetched batches)."""
        pos = self._trainer_position()
        if pos is not None:
            return pos
        if self._train_sampler is not None:
            return self._train_sampler.next_batch
        return self._next_batch

    def state_dict(self) -> dict:
        return {
            "seed": self.seed,
            "batch_size": self.batch_size,
            "batches_per_epoch": self.batches_per_epoch,
            "global_batch": self._current_batch(),
        }

    def load_state_dict(self, state: dict) -> None:
        for k in ("seed", "batch_size", "batches_per_epoch"):
            if k in state and int(state[k]) != getattr(self, k):
                raise ValueError(
                    f"checkpoint data state has {k}={state[k]} but this data module has {k}={getattr(self, k)}; "
                    "resuming would draw different training windows"
                )
        self.set_step(int(state.get("global_batch", 0)))

    # --- accessors -----------------------------------------------------------------------

    def _dataset(self, split: str) -> Dataset:
        if self.manifest is None:
            raise RuntimeError("ViolinDataModule: call prepare_data() and setup() first")
        if split not in self._datasets:
            raise ValueError(f"the {split} split is empty")
        return self._datasets[split]

    def dataset(self, split: str) -> Dataset:
        """The window dataset of ``split`` (``train`` / ``val`` / ``test``)."""
        return self._dataset(split)

    @property
    def stats(self) -> dict[str, np.ndarray]:
        """``motion_mean/std [77,3]``, ``mel_mean/std [n_mels]`` float32, training split only."""
        if self.manifest is None:
            raise RuntimeError("ViolinDataModule: call prepare_data() and setup() first")
        return self.manifest.stats

    @property
    def performers(self) -> list[str]:
        """Performer names; ``batch["performer"]`` indexes this list (known before ``setup`` only
        when configured)."""
        if self._performers is None:
            raise RuntimeError("ViolinDataModule: performers are known after setup() (or configure `performers`)")
        return self._performers

    @property
    def n_performers(self) -> int:
        return len(self.performers)

    @property
    def n_pitches(self) -> int:
        return self.pitch_max - self.pitch_min + 1

    def split_take_names(self, split: str) -> list[str]:
        return [t.name for t in self._take_entries if t.split == split]

    def full_take(self, take: int | str) -> dict:
        """A whole take for long-form evaluation: memory-mapped ``motion [F,77,3]``, ``violin [F,4,3]``
        (world pose), ``mel [F,n_mels]``, ``midi [F,3,P]``, ``mask [F]``, plus ``performer`` (index),
        ``take`` (index), ``name``, ``piece``, ``split``, ``fps``."""
        if self.manifest is None:
            raise RuntimeError("ViolinDataModule: call prepare_data() and setup() first")
        i = self.take_names.index(take) if isinstance(take, str) else int(take)
        a = self.store.get(i)
        t = self._take_entries[i]
        return {
            "motion": a["motion"], "violin": a["violin"], "mel": a["mel"], "midi": a["midi"], "mask": a["valid"],
            "performer": int(self.perf_idx[i]), "take": i, "name": t.name, "piece": t.piece, "split": t.split,
            "fps": self.fps,
        }  # fmt: skip

    def test_takes(self) -> list[dict]:
        """:meth:`full_take` of every test take (memory-mapped, nothing is loaded yet)."""
        return [self.full_take(n) for n in self.split_take_names("test")]

    def has_takes(self) -> bool:
        """Whether ``data_dir`` holds any take (a ``<take>/meta.json`` outside hidden folders)."""
        if not self.data_dir.is_dir():
            return False
        return any(p for p in self.data_dir.rglob("meta.json") if not p.parent.name.startswith("."))

    def describe(self) -> str:
        """One line per split: takes, windows, dropped windows."""
        lines = []
        for s in ("train", "val", "test"):
            names = self.split_take_names(s)
            ds = self._datasets.get(s)
            n = ds.n_windows if isinstance(ds, TrainWindows) else (len(ds) if ds is not None else 0)
            lines.append(f"{s}: {len(names)} takes, {n} windows, {self.dropped_windows.get(s, 0)} dropped")
        return "\n".join(lines)


def _plain(value):
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(value, (DictConfig, ListConfig)):
        return OmegaConf.to_container(value, resolve=True)
    return value
