"""DDP equals one process: the global batch, its stream keyed by the global sample index, the global
masked mean, sharded evaluation.

The default suite checks the pieces in-process: one process still draws the stream it drew before
(values recorded from the code before the re-keying), the ranks and micro-batches share out one
global batch, a batch size that does not divide is refused, evaluation shards are disjoint whole
batches, and two half-batches with the all-reduced counts give one process's gradient (a simulated
all-reduce). The slow tests train the smoke experiment's M and A for 20 steps with 2 gloo processes
and with 1, at the same global batch, and compare the parameters and the validation metrics.
Dropout is 0 in the smoke configs (``conf/task_experiment/*/smoke.yaml``): under DDP each rank would
draw its dropout masks from its own global RNG, which is not one process's stream.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import torch.distributed as dist

from tests.conftest import compose_config
from tests.test_motion_diffusion import ToyDataModule, collate, make_m, toy_batches, trainer
from violin_lightning.data.datamodule import EvalShardSampler, Partition, ViolinDataModule
from violin_lightning.errors import InputError
from violin_lightning.models.components.rolls import roll_losses
from violin_lightning.models.motion.losses import GlobalBatchDraws

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# ------------------------------------------------------------------------- one process is unchanged


def test_one_process_draws_the_noise_it_drew_before_the_rekeying():
    """M's timesteps and noise of steps 0-3 on one process: recorded from the code that keyed them by
    ``(noise_seed, global_step, rank)``, before they were drawn for the global batch."""
    m = make_m(compute_ard=False)
    seen = []
    q_sample = m.diffusion.q_sample

    def record(x0, t, noise):
        seen.append((int(m.global_step), t.tolist(), [round(float(v), 6) for v in noise[:, 0, 0, 0]],
                     float(noise.sum())))
        return q_sample(x0, t, noise)

    m.diffusion.q_sample = record
    m.validation_step = lambda *a, **k: None
    trainer(max_steps=4, limit_val_batches=0).fit(m, datamodule=ToyDataModule())
    want = [
        (0, [44, 39], [-0.250579, -0.559068], -58.9581),
        (1, [19, 27], [-0.431865, 0.742161], 60.1152),
        (2, [41, 38], [0.100494, 0.22521], -3.4933),
        (3, [19, 5], [-0.714628, 0.927932], -32.3009),
    ]
    assert [s[:3] for s in seen] == [w[:3] for w in want]
    assert [s[3] for s in seen] == pytest.approx([w[3] for w in want], abs=1e-3)


# ------------------------------------------------------------------------- the global batch


def _fake_trainer(world: int, rank: int, accumulate: int = 1, step: int = 0):
    return SimpleNamespace(world_size=world, global_rank=rank, accumulate_grad_batches=accumulate, global_step=step)


@pytest.fixture(scope="module")
def dm(tmp_path_factory):
    from tests._takes import make_dataset

    root = tmp_path_factory.mktemp("ddp_dm")
    make_dataset(root / "data", n_performers=2, n_pieces=4, n_frames=300)
    d = ViolinDataModule(str(root / "data"), window=64, hop=64, batch_size=8, train_windows_per_epoch=64,
                         eval_batch_size=3)
    d.prepare_data()
    d.setup("fit")
    return d


def _loader_indices(d, n_batches: int) -> list[list[int]]:
    out = []
    for i, b in enumerate(d.train_dataloader()):
        if i == n_batches:
            break
        out.append(b["index"].tolist())
    return out


@pytest.mark.parametrize(("world", "accumulate"), [(2, 1), (4, 1), (2, 2), (1, 4)])
def test_ranks_and_micro_batches_share_out_one_global_batch(dm, world, accumulate):
    try:
        dm.trainer = None
        dm.set_step(0)  # without a trainer the loader continues where the last one stopped
        whole = _loader_indices(dm, 6)  # one process: global batches 0..5, 8 samples each
        assert whole == [list(range(8 * b, 8 * b + 8)) for b in range(6)]
        for step in (0, 3):  # also from a resumed position
            shares = {}
            for r in range(world):
                dm.trainer = _fake_trainer(world, r, accumulate, step)
                assert dm.local_batch_size == 8 // (world * accumulate)
                shares[r] = _loader_indices(dm, 2 * accumulate)  # two global batches
            for b in range(2):
                got = sorted(g for r in range(world) for mb in shares[r][b * accumulate : (b + 1) * accumulate]
                             for g in mb)
                assert got == whole[step + b]
    finally:
        dm.trainer = None


def test_a_global_batch_that_does_not_divide_is_refused(dm):
    with pytest.raises(InputError, match=r"data.batch_size=10 .*world size 4 .*accumulate_grad_batches=1 = 4"):
        Partition(10, world_size=4)
    with pytest.raises(InputError, match=r"data.batch_size=10 .*world size 2 .*accumulate_grad_batches=3 = 6"):
        Partition(10, world_size=2, accumulate=3)
    try:
        dm.trainer = _fake_trainer(3, 0)
        with pytest.raises(InputError, match=r"data.batch_size=8 .*world size 3"):
            dm.train_dataloader()
    finally:
        dm.trainer = None
    assert Partition(260, world_size=4, accumulate=5).local == 13  # the paper's batch on 4 devices


def test_whole_batch_loader_is_one_process_batches_on_every_rank(dm):
    try:
        dm.trainer = None
        dm.set_step(0)
        want = [b["index"].tolist() for _, b in zip(range(3), dm.train_dataloader(), strict=False)]
        for r in range(2):
            dm.trainer = _fake_trainer(2, r)
            got = [b["index"].tolist() for _, b in zip(range(3), dm.whole_batch_dataloader(), strict=False)]
            assert got == want
    finally:
        dm.trainer = None


# ------------------------------------------------------------------------- sharded evaluation


@pytest.mark.parametrize("n", [11, 12, 2])
def test_eval_shards_are_one_process_batches_dealt_round_robin(n):
    ds = list(range(n))
    bs = 4
    one = [ds[i : i + bs] for i in range(0, n, bs)]
    seen = []
    for world in (2, 3):
        shards = [list(EvalShardSampler(ds, bs, world, r)) for r in range(world)]
        assert sorted(i for s in shards for i in s) == ds  # every window exactly once
        for r, s in enumerate(shards):
            batches = [s[i : i + bs] for i in range(0, len(s), bs)]
            assert batches == one[r::world]  # the same batches as one process, numbered r, r + world, ...
            assert len(EvalShardSampler(ds, bs, world, r)) == len(s)
        seen.append(shards)
    assert list(EvalShardSampler(ds, bs, 1, 0)) == ds


def test_val_loader_shards_the_split(dm):
    try:
        n = len(dm.dataset("val"))
        dm.trainer = None
        one = [b["index"].tolist() for b in dm.val_dataloader()]
        assert [i for b in one for i in b] == list(range(n)) and n > 3
        shards = []
        for r in range(2):
            dm.trainer = _fake_trainer(2, r)
            shards.append([b["index"].tolist() for b in dm.val_dataloader()])
        assert shards[0] == one[0::2] and shards[1] == one[1::2]
    finally:
        dm.trainer = None


def test_an_eval_split_with_fewer_batches_than_ranks_is_refused(dm):
    try:
        dm.trainer = _fake_trainer(5, 0)  # 10 validation windows in 4 batches of 3
        with pytest.raises(InputError,
                           match=r"val split has 10 windows, 4 batch\(es\) of data.eval_batch_size=3, fewer "
                                             r"than the 5 ranks .* at most 2"):
            dm.val_dataloader()
        dm.trainer = _fake_trainer(4, 3)
        assert [b["index"].tolist() for b in dm.val_dataloader()] == [[9]]
    finally:
        dm.trainer = None


def _eval_cfg(d, n_windows):
    """An evaluate config's data and window settings over the module's dataset (validation split)."""
    from omegaconf import OmegaConf

    data = {"_target_": "violin_lightning.data.datamodule.ViolinDataModule", "data_dir": str(d.data_dir), "window": 64,
            "hop": 64, "batch_size": 8, "train_windows_per_epoch": 64, "eval_batch_size": 3}  # fmt: skip
    return OmegaConf.create({"data": data, "split": "val", "n_windows": n_windows})


def _shards(loader) -> list[list[int]]:
    return [b["index"].tolist() for b in loader]


def test_evaluate_shards_its_first_n_windows_over_the_ranks(dm):
    """violin-evaluate's loader (``evaluation._test_data``) under a trainer of world size 2: the first
    7 of the 10 validation windows in batches of 3 ([0-2], [3-5], [6]), rank 0 the first and third
    batch, rank 1 the second; every window once. All 10: [0-2], [6-8] and [3-5], [9]. One process
    (no trainer, or a world of 1) takes every window in order."""
    from violin_lightning.evaluation import _test_data

    want = {7: ([[0, 1, 2], [6]], [[3, 4, 5]]), None: ([[0, 1, 2], [6, 7, 8]], [[3, 4, 5], [9]])}
    for n, (rank0, rank1) in want.items():
        got = [_shards(_test_data(_eval_cfg(dm, n), {}, _fake_trainer(2, r))[4]) for r in range(2)]
        assert got == [rank0, rank1]
        flat = [sorted(i for b in g for i in b) for g in got]
        assert not set(flat[0]) & set(flat[1]) and sorted(flat[0] + flat[1]) == list(range(n or 10))
        for tr in (None, _fake_trainer(1, 0)):
            _, _, ds, n_win, loader = _test_data(_eval_cfg(dm, n), {}, tr)
            assert n_win == (n or 10) == len(loader.sampler)
            assert [i for b in _shards(loader) for i in b] == list(range(n_win))


def test_evaluate_refuses_fewer_batches_than_ranks_naming_n_windows(dm):
    from violin_lightning.evaluation import _test_data

    with pytest.raises(InputError, match=r"^the val split's first n_windows=4 has 4 windows, 2 batch\(es\) of "
                                         r"data.eval_batch_size=3, fewer than the 3 ranks .* at most 1$"):  # fmt: skip
        _test_data(_eval_cfg(dm, 4), {}, _fake_trainer(3, 2))
    with pytest.raises(InputError, match=r"^the val split has 10 windows, 4 batch\(es\)"):
        _test_data(_eval_cfg(dm, None), {}, _fake_trainer(5, 0))
    with pytest.raises(InputError, match=r"first n_windows=2 has 2 windows, 1 batch\(es\) .* the 3 ranks .*; there are "
                                         r"fewer windows than ranks: use at most 2 ranks$"):  # fmt: skip
        _test_data(_eval_cfg(dm, 2), {}, _fake_trainer(3, 0))


def test_a_ddp_trainer_knows_its_rank_and_world_when_built(monkeypatch):
    """What evaluate keys its loader and device on: a Lightning DDP trainer of 2 CPU processes holds its
    world size and global rank from construction on, before any process is started; in the process
    Lightning starts for rank 1 (``LOCAL_RANK=1`` in its environment) the rank is 1. The models go to
    the rank's device."""
    import lightning as L
    from lightning.fabric.utilities import rank_zero as fabric_rank_zero
    from lightning.pytorch.utilities import rank_zero as pl_rank_zero
    from lightning_utilities.core import rank_zero as util_rank_zero
    from omegaconf import OmegaConf

    from violin_lightning.evaluation import _device

    # Building a Trainer sets the process-wide rank of rank_zero_only; put it back afterwards, or the
    # loggers of later tests in this process would believe they run on rank 1 and write nothing.
    for mod in (fabric_rank_zero, pl_rank_zero, util_rank_zero):
        monkeypatch.setattr(mod.rank_zero_only, "rank", getattr(mod.rank_zero_only, "rank", 0))
    for local_rank in (0, 1):
        if local_rank:
            monkeypatch.setenv("LOCAL_RANK", str(local_rank))
        tr = L.Trainer(accelerator="cpu", devices=2, strategy="ddp", logger=False, enable_progress_bar=False)
        assert (tr.world_size, tr.global_rank, tr.is_global_zero) == (2, local_rank, local_rank == 0)
        assert _device(OmegaConf.create({"device": "cpu"}), tr) == tr.strategy.root_device == torch.device("cpu")


def test_evaluate_s_per_window_is_a_ranks_seconds_over_its_windows(dm):
    """``_score_over_seeds`` with a stand-in trainer whose test run 'samples' for 1.5 s: rank 1 of 2
    holds 3 of the first 7 windows (0.5 s a window), rank 0 holds 4; the mean over two seeds."""
    from violin_lightning.evaluation import _score_over_seeds, _test_data

    class Trainer(SimpleNamespace):
        def test(self, module, dataloaders, verbose):
            module._sample_seconds = 1.5
            return [{"test/l1": 0.25}]

    for rank, per_window in ((1, 0.5), (0, 0.375)):
        tr = Trainer(world_size=2, global_rank=rank)
        loader = _test_data(_eval_cfg(dm, 7), {}, tr)[4]
        m = SimpleNamespace(_sample_seconds=0.0)
        row, _, seed_rows = _score_over_seeds(tr, m, loader, "M", [0, 1], {}, "raw")
        assert row["s/window"] == pytest.approx(per_window) and row["L1"] == 0.25
        assert [r["s/window"] for r in seed_rows[:2]] == pytest.approx([per_window] * 2)


# ------------------------------------------------------------------------- the global masked mean


class _AllReduce:
    """A simulated all-reduce over ranks run one after the other: a first pass records each rank's
    counts in call order, then ``counts(rank)`` returns the sums over the ranks divided by the world
    size, as :func:`violin_lightning.models.components.ddp.ddp_counts` does."""

    def __init__(self, world: int) -> None:
        self.world, self.seen = world, {r: [] for r in range(world)}

    def recorder(self, rank: int):
        def counts(n):
            self.seen[rank].append(float(n))
            return n.clamp_min(1)

        return counts

    def counts(self, rank: int):
        totals = [sum(c) for c in zip(*self.seen.values(), strict=True)]
        it = iter(totals)
        return lambda n: torch.tensor(max(next(it), 1.0)) / self.world


def _grads(module, loss) -> torch.Tensor:
    module.zero_grad()
    loss.backward()
    return torch.cat([p.grad.flatten() for p in module.parameters() if p.grad is not None]).clone()


def test_half_batches_with_the_all_reduced_count_give_one_process_gradient():
    """M with its loss terms that carry masks (pose, contact, bone) and the guide's dropout and
    jitter: rank r of 2 takes rows 2r, 2r+1 of the global batch's draws; with the all-reduced counts
    the mean of the two ranks' gradients (DDP's average) is the gradient of one process on the whole."""
    torch.manual_seed(0)
    items = toy_batches(4)
    for i, it in enumerate(items):  # masks and guides differ between the halves
        it["mask"][: 2 + 3 * i] = False
        it["guide"] = torch.rand(it["mask"].shape[0], 18)
        it["guide"][:, 4] = (torch.arange(it["mask"].shape[0]) % (i + 2) == 0).float()
        it["guide"][:, 8] = 0.25 * (i % 4)
        it["guide_points"] = 0.01 * torch.randn(it["mask"].shape[0], 2, 3)
        it["index"] = torch.tensor(40 + i)  # global batch 10 of 4 samples
    m = make_m(compute_ard=False, loss_weights={"contact": 1.0, "bow_contact": 0.5, "bone": 0.1, "foot": 0.1},
               guide_conditioning=True, guide_jitter=2.0, guide_dropout=0.3, d_model=16)  # fmt: skip
    with torch.no_grad():  # a non-zero output layer, so that every term has a gradient
        m.net.out.weight.normal_(0, 0.02)
    whole = collate(items)

    def draws(rows):
        return GlobalBatchDraws(torch.Generator().manual_seed(7), 4, rows)

    ref_loss = m.compute_losses(whole, generator=draws(whole["index"] % 4))["loss"]
    ref = _grads(m, ref_loss)
    halves = [collate(items[:2]), collate(items[2:])]
    red = _AllReduce(2)
    for r, h in enumerate(halves):
        m.compute_losses(h, generator=draws(h["index"] % 4), counts=red.recorder(r))
    assert red.seen[0] != red.seen[1]  # the halves' counts differ: a mean of per-rank means would be wrong
    grads, losses = [], []
    for r, h in enumerate(halves):
        out = m.compute_losses(h, generator=draws(h["index"] % 4), counts=red.counts(r))
        losses.append(out["loss"])
        grads.append(_grads(m, out["loss"]))
    avg = (grads[0] + grads[1]) / 2
    # float32 rounding of gradients up to ~500: relative to the whole gradient's scale
    assert float((avg - ref).norm() / ref.norm()) < 1e-6
    torch.testing.assert_close(avg, ref, rtol=1e-5, atol=1e-6 * float(ref.abs().max()))
    torch.testing.assert_close((losses[0] + losses[1]).detach() / 2, ref_loss.detach(), rtol=1e-5, atol=0)
    plain = [_grads(m, m.compute_losses(h, generator=draws(h["index"] % 4))["loss"]) for h in halves]
    assert not torch.allclose((plain[0] + plain[1]) / 2, ref, rtol=1e-3, atol=1e-6)


def test_roll_losses_with_the_all_reduced_counts_are_the_global_means():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(4, 10, 3, 6, generator=g)
    midi = (torch.rand(4, 10, 3, 6, generator=g) > 0.7).float()
    mask = torch.ones(4, 10, dtype=torch.bool)
    mask[1, 6:] = False
    mask[3, 2:] = False
    whole = roll_losses(logits, midi, mask)
    red = _AllReduce(2)
    parts = [slice(0, 1), slice(1, 4)]  # unequal halves
    for r, p in enumerate(parts):
        roll_losses(logits[p], midi[p], mask[p], counts=red.recorder(r))
    outs = [roll_losses(logits[p], midi[p], mask[p], counts=red.counts(r)) for r, p in enumerate(parts)]
    for k in whole:
        assert float(outs[0][k] + outs[1][k]) / 2 == pytest.approx(float(whole[k]), rel=1e-6), k
    plain = [roll_losses(logits[p], midi[p], mask[p]) for p in parts]
    assert abs(float(plain[0]["loss"] + plain[1]["loss"]) / 2 - float(whole["loss"])) > 1e-3


def test_global_batch_draws_are_the_generator_alone_for_one_process():
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    d = GlobalBatchDraws(g1, 5, torch.arange(5))
    assert torch.equal(d.randint(0, 50, (5,), "cpu"), torch.randint(0, 50, (5,), generator=g2))
    assert torch.equal(d.randn((5, 2, 3), torch.zeros(())), torch.randn(5, 2, 3, generator=g2))
    assert torch.equal(d.rand((5,), "cpu"), torch.rand(5, generator=g2))
    # a rank's rows are those rows of the whole batch's draws
    full = torch.randn(6, 4, generator=torch.Generator().manual_seed(1))
    part = GlobalBatchDraws(torch.Generator().manual_seed(1), 6, torch.tensor([4, 5])).randn((2, 4), torch.zeros(()))
    assert torch.equal(part, full[4:])


# ------------------------------------------------------------------------- 2 gloo processes (slow)


def _measure_resolution(key: str) -> float:
    """What a measure of positions' differences may differ by when the positions agree only to float32: the
    resolution of a coordinate of up to 2 m (2 m x float32's eps) through the measure, in its unit. Foot speed
    (mm/s) is 1000 x fps x a difference of two positions; bone-length std (mm) is 1000 x a difference of two.
    Every other measure: 1e-7 (its relative tolerance does the rest)."""
    import yaml

    res_m = 2.0 * float(np.finfo(np.float32).eps)
    fps = float(yaml.safe_load((Path(__file__).parents[1] / "conf/experiment/smoke.yaml").read_text())["data"]["fps"])
    if "foot_speed" in key:
        return 1000.0 * fps * 2 * res_m
    if "bone_std" in key:
        return 1000.0 * 2 * res_m
    return 1e-7


def _train(task: str, devices: int, root: Path, out: Path, overrides: list[str]) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    env.pop("MASTER_PORT", None)
    cmd = [sys.executable, str(ROOT / "tests" / "ddp_worker.py"), "--task", task, "--devices", str(devices),
           "--steps", "20", "--root", str(root), "--out", str(out), *overrides]  # fmt: skip
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-4000:]


def _key_bias_slices(params: dict) -> dict:
    """The attention key biases: softmax is invariant to them, so their true gradient is 0 and Adam
    turns float rounding (which differs with the summation order of the all-reduce) into lr-sized
    steps; they are compared apart, to an absolute bound of 20 steps at the learning rate."""
    out = {}
    for k, v in params.items():
        if k.endswith(("in_proj_bias", "qkv.bias")):
            n = v.shape[0] // 3
            out[k] = slice(n, 2 * n)
    return out


def _compare(one: Path, two: Path, lr: float, steps: int = 20) -> None:
    a, b = torch.load(one / "params.pt"), torch.load(two / "params.pt")
    init = torch.load(one / "params0.pt")
    assert a.keys() == b.keys()
    keys = _key_bias_slices(a)
    moved = 0.0
    for k in a:
        if not a[k].is_floating_point():
            assert torch.equal(a[k], b[k]), k
            continue
        x, y = a[k].clone(), b[k].clone()
        if k in keys:
            s = keys[k]
            assert float((x[s] - y[s]).abs().max()) <= 2 * lr * steps, k
            x[s], y[s] = 0.0, 0.0
        scale = float(x.abs().max())
        assert float((x - y).abs().max()) <= 1e-5 * max(scale, 1e-12), (k, float((x - y).abs().max()), scale)
        moved = max(moved, float((a[k] - init[k]).abs().max()) / max(scale, 1e-12))
    assert moved > 1e-2  # training moved the parameters: the comparison is not of two initial states
    # the two ranks' training samples are, step by step, the one process's
    whole = json.loads((one / "train_index_rank0.json").read_text())
    ranks = [json.loads((two / f"train_index_rank{r}.json").read_text()) for r in range(2)]
    assert len(whole) == steps and [sorted(r0 + r1) for r0, r1 in zip(*ranks, strict=True)] == whole
    # sharded validation: every window exactly once, the same metrics
    val = [json.loads((two / f"val_index_rank{r}.json").read_text()) for r in range(2)]
    assert not set(val[0]) & set(val[1])
    assert sorted(val[0] + val[1]) == json.loads((one / "val_index_rank0.json").read_text())
    m1, m2 = json.loads((one / "metrics.json").read_text()), json.loads((two / "metrics.json").read_text())
    assert m1.keys() == m2.keys() and len(m1) >= 5
    for k in m1:
        assert m2[k] == pytest.approx(m1[k], rel=1e-5, abs=_measure_resolution(k)), k


def _gloo() -> None:
    if not dist.is_available() or not dist.is_gloo_available():
        pytest.skip("torch.distributed with gloo is not available")


@pytest.mark.slow  # four training runs of the smoke M in subprocesses: ~1-2 min on 2 shared cores
def test_ddp_m_equals_one_process(tmp_path):
    """M at the smoke experiment's global batch of 4 (2 per rank), with the masked terms whose counts
    differ between ranks (the contact losses on the guide's sounding and stopped frames) and the
    guide's dropout and jitter drawn for the global batch. Validation in batches of 5: 3 batches, two on
    rank 0 and one on rank 1, and only the first sampled (``val_sample_batches: 1``), so rank 1 scores
    no window and must still take part in the metrics' syncs."""
    _gloo()
    over = ["model.compute_ard=false", "model.loss_weights.contact=1.0", "model.loss_weights.bow_contact=1.0",
            "model.guide_conditioning=true", "model.guide_jitter=2", "+data.eval_batch_size=5"]  # fmt: skip
    _train("m", 1, tmp_path, tmp_path / "one", over)
    _train("m", 2, tmp_path, tmp_path / "two", over)
    _compare(tmp_path / "one", tmp_path / "two", lr=1e-4)


@pytest.mark.slow  # ~1 min on 2 shared cores
def test_ddp_a_equals_one_process(tmp_path):
    """A at the smoke experiment's global batch of 4, with its string-feature statistics estimated at fit
    start (on whole global batches on every rank) and the velocity loss's active-note counts, which
    differ between ranks."""
    _gloo()
    _train("a", 1, tmp_path, tmp_path / "one", ["+data.eval_batch_size=5"])
    _train("a", 2, tmp_path, tmp_path / "two", ["+data.eval_batch_size=5"])  # uneven: 2 batches and 1
    _compare(tmp_path / "one", tmp_path / "two", lr=1e-4)


# ------------------------------------------------------------------------- violin-evaluate on 2 gloo processes (slow)


def _violin_evaluate(root: Path, out: str, *more: str) -> subprocess.CompletedProcess:
    """``violin-evaluate`` on the smoke models of ``root``: 4 arms (M unguided; M guided by the true MIDI with
    planted feet; M snapped onto T's notes; the mean pose snapped onto the MIDI) over seeds 0 and 1, and the
    baselines, on the first 11 test windows in batches of 3; A also judges. Every rank records the windows
    of each test run (:class:`tests.ddp_worker.RecordTestWindows`)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", HYDRA_FULL_ERROR="1")
    env.pop("MASTER_PORT", None)
    a = root / "runs" / "a" / "latest.ckpt"
    cmd = [str(Path(sys.executable).parent / "violin-evaluate"), "experiment=smoke", f"paths.root_dir={root}",
           f"paths.output_dir={root}/{out}", f"hydra.run.dir={root}/{out}", f"ckpt={root}/arms.yaml", f"a_ckpt={a}",
           f"judge_a_ckpt={a}", "seeds=[0,1]", "steps=4", "n_windows=11", "+data.eval_batch_size=3",
           f"out={root}/{out}/table",
           "+callbacks.record._target_=tests.ddp_worker.RecordTestWindows", f"+callbacks.record.out={root}/{out}",
           *more]  # fmt: skip
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr[-4000:]
    return res


def _same_table(one: Path, two: Path) -> None:
    """The same rows in the same order, every numeric column but s/window within 1e-5 relative; a row
    of spreads over seeds (float rounding where M hardly depends on the seed) within 1e-5 of the
    scale of its mean row."""
    from violin_lightning.metrics.table import read_table

    (a, pa), (b, pb) = read_table(one), read_table(two)
    assert [r["method"] for r in a] == [r["method"] for r in b] and len(a) >= 7
    by_name = {r["method"]: r for r in a}
    for x, y in zip(a, b, strict=True):
        scale = by_name[x["method"].split(" (std over")[0] + " (seed 0)"] if "(std over" in x["method"] else x
        for k in x:
            if isinstance(x[k], str):  # the group table's metric column
                assert x[k] == y[k]
                continue
            if k in ("method", "s/window") or x[k] is None or y[k] is None:
                assert (x[k] is None) == (y[k] is None) or k == "s/window", (x["method"], k)
                continue
            tol = 1e-5 * max(abs(scale[k]) if scale.get(k) is not None else 0.0, abs(x[k]), 1e-12)
            assert abs(x[k] - y[k]) <= tol, (x["method"], k, x[k], y[k])
    assert pa == {k: v for k, v in pb.items() if k != "ranks"} and pb["ranks"].startswith("2 (DDP)")


@pytest.mark.slow  # trains the smoke A, M and T (~20 s), then violin-evaluate twice: ~2 min on 2 shared cores
def test_violin_evaluate_on_two_processes_equals_one(tmp_path):
    """``violin-evaluate trainer=ddp`` on 2 gloo CPU processes (Lightning starts rank 1 by running the
    command again): each rank scores its shard of the 11 windows (batches [0-2], [6-8] on rank 0 and
    [3-5], [9-10] on rank 1) in every one of the 10 test runs, one table is printed and written, and it
    equals one process's table (its seeds and group tables too) in every column but s/window."""
    _gloo()
    from violin_lightning.commands.train import train

    for task in ("a", "m", "t"):
        train(compose_config(f"train_{task}", tmp_path, [f"paths.output_dir={tmp_path}/run_{task}"]))
    m = tmp_path / "runs" / "m" / "latest.ckpt"
    (tmp_path / "arms.yaml").write_text(
        f'"M": {m}\n"M guided (MIDI), planted": '
        f'{{ckpt: {m}, guide: {{source: midi, mode: constrain}}, skeleton: planted}}\n'
        f'"M snap (T)": {{ckpt: {m}, guide: {{source: t, mode: snap}}}}\n'
        '"Mean pose snapped (MIDI)": {ckpt: mean, guide: {source: midi, mode: snap}}\n'
    )
    runs = {"one": _violin_evaluate(tmp_path, "one"),
            "two": _violin_evaluate(tmp_path, "two", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2",
                                    "trainer.precision=32-true")}  # fmt: skip
    for res in runs.values():  # global rank 0 alone prints the table
        assert sum(line.startswith("table: ") for line in res.stdout.splitlines()) == 1, res.stdout[-2000:]
    one = json.loads((tmp_path / "one" / "test_index_rank0.json").read_text())
    two = [json.loads((tmp_path / "two" / f"test_index_rank{r}.json").read_text()) for r in range(2)]
    assert not (tmp_path / "one" / "test_index_rank1.json").exists()
    kinds = ["MotionDiffusionModule"] * 6 + ["PoseBaseline"] * 4  # 3 M rows x 2 seeds, the snapped mean, 3 baselines
    assert [k for k, _ in one] == [k for k, _ in two[0]] == [k for k, _ in two[1]] == kinds
    assert all(w == list(range(11)) for _, w in one)
    assert all(w == [0, 1, 2, 6, 7, 8] for _, w in two[0]) and all(w == [3, 4, 5, 9, 10] for _, w in two[1])
    for name in ("table", "table_groups", "table_seeds"):
        _same_table(tmp_path / "one" / f"{name}.csv", tmp_path / "two" / f"{name}.csv")


# ------------------------------------------------------------------------- accumulation, one process


class _IndexedToy(ToyDataModule):
    """The toy windows with global sample numbers, in micro-batches of ``micro``."""

    def __init__(self, micro: int) -> None:
        super().__init__(n=4)
        for i, it in enumerate(self.items):
            it["index"] = torch.tensor(i)
        self.micro = micro

    def train_dataloader(self):
        from torch.utils.data import DataLoader

        return DataLoader(self.items, batch_size=self.micro, shuffle=False, collate_fn=collate)


def _recorded_draws(accumulate: int) -> list[tuple[int, list[int], list[float]]]:
    m = make_m(compute_ard=False)
    seen = []
    q_sample = m.diffusion.q_sample

    def record(x0, t, noise):
        seen.append((int(m.global_step), t.tolist(), noise[:, 0, 0, 0].tolist()))
        return q_sample(x0, t, noise)

    m.diffusion.q_sample = record
    m.validation_step = lambda *a, **k: None
    trainer(max_steps=1, limit_val_batches=0, accumulate_grad_batches=accumulate).fit(m,
            datamodule=_IndexedToy(4 // accumulate))
    return seen


def test_accumulated_micro_batches_take_their_rows_of_the_global_batch_draws():
    """Under a real Trainer with accumulate_grad_batches=2, the two micro-batches of step 0 draw the
    timesteps and noise that one whole batch of 4 draws (before the global batch, each micro-batch
    drew its own from the same seed)."""
    whole = _recorded_draws(1)
    parts = _recorded_draws(2)
    assert [s for s, _, _ in parts] == [0, 0] and len(whole) == 1
    assert parts[0][1] + parts[1][1] == whole[0][1]
    assert parts[0][2] + parts[1][2] == pytest.approx(whole[0][2], abs=0)
