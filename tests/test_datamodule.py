"""ViolinDataModule: batch contract, windows, prev frames, masks, deterministic resumable sampling."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from tests._takes import make_dataset, make_take
from violin_lightning.data import cache as C
from violin_lightning.data.datamodule import ViolinDataModule, allowed_starts


def _dm(data, **kw):
    kw.setdefault("window", 128)
    kw.setdefault("batch_size", 4)
    kw.setdefault("train_windows_per_epoch", 16)
    dm = ViolinDataModule(str(data), **kw)
    dm.prepare_data()
    dm.setup("fit")
    return dm


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("dm")
    make_dataset(root / "data", n_performers=2, n_pieces=4, n_frames=300)
    t = make_take(300, performer="perf0", piece="piece01", seed=77)  # a gappy take in some split
    t.joints[150:200] = np.nan
    t.save(root / "data" / "perf0_piece01b")
    return root / "data"


def test_batch_contract(data):
    dm = _dm(data)
    assert dm.performers == ["perf0", "perf1"] and dm.n_performers == 2
    assert (dm.fps, dm.pitch_min, dm.pitch_max) == (60, 55, 102)
    for loader in (dm.train_dataloader(), dm.val_dataloader(), dm.test_dataloader()):
        b = next(iter(loader))
        B = b["motion"].shape[0]
        want = {
            "motion": ((B, 128, 77, 3), torch.float32), "prev": ((B, 4, 77, 3), torch.float32),
            "prev_mask": ((B, 4), torch.bool), "mel": ((B, 128, 128), torch.float32),
            "midi": ((B, 128, 3, 48), torch.float32), "performer": ((B,), torch.long),
            "mask": ((B, 128), torch.bool), "take": ((B,), torch.long), "index": ((B,), torch.long),
            "start": ((B,), torch.long), "guide": ((B, 128, 18), torch.float32),
            "guide_points": ((B, 128, 2, 3), torch.float32),
        }  # fmt: skip
        assert {k: (tuple(v.shape), v.dtype) for k, v in b.items()} == want
    st = dm.stats
    assert st["motion_mean"].shape == (77, 3) and st["mel_std"].shape == (128,)


def test_windows_equal_the_cache_slices(data):
    dm = _dm(data)
    ds = dm.dataset("train")
    for g in range(12):
        ti, s = ds.locate(g)
        item = ds[g]
        full = dm.full_take(ti)
        assert 0 <= s <= full["motion"].shape[0] - 128
        np.testing.assert_array_equal(item["motion"].numpy(), full["motion"][s : s + 128])
        np.testing.assert_array_equal(item["mel"].numpy(), full["mel"][s : s + 128])
        np.testing.assert_array_equal(item["midi"].numpy(), full["midi"][s : s + 128])
        np.testing.assert_array_equal(item["mask"].numpy(), full["mask"][s : s + 128])
        k = min(s, 4)
        np.testing.assert_array_equal(item["prev"][4 - k :].numpy(), full["motion"][s - k : s])
        assert not item["prev_mask"][: 4 - k].any() and (item["prev"][: 4 - k] == 0).all()
        assert int(item["performer"]) == dm.performers.index(dm.manifest.takes[ti].performer)
        assert dm.take_names[int(item["take"])] == dm.manifest.takes[ti].name
        assert dm.manifest.takes[ti].split == "train"
        assert (int(item["index"]), int(item["start"])) == (g, s)
    test = dm.dataset("test")
    for i in range(len(test)):
        assert (int(test[i]["index"]), int(test[i]["start"])) == (i, test.locate(i)[1])


def test_eval_windows_deterministic_padding_and_prev_mask(data):
    dm = _dm(data, hop=100)
    ds = dm.dataset("val")
    val_names = dm.split_take_names("val")
    assert val_names and all(dm.manifest.takes[dm.take_names.index(n)].split == "val" for n in val_names)
    locs = [ds.locate(i) for i in range(len(ds))]
    n_clean = sum(1 for n in val_names if n != "perf0_piece01b")
    # 300 frames, hop 100 -> starts 0, 100, 200 (the last padded: 100 real frames)
    assert sum(1 for t, _ in locs if dm.take_names[t] != "perf0_piece01b") == 3 * n_clean
    assert sorted({s for _, s in locs}) <= [0, 100, 200]
    for i, (t, s) in enumerate(locs):
        it = ds[i]
        full = dm.full_take(t)
        n = min(128, 300 - s)
        assert it["mask"][n:].sum() == 0 and (it["mask"][:n].numpy() == full["mask"][s : s + n]).all()
        assert (it["midi"][n:] == 0).all()
        if n < 128:
            assert (it["motion"][n:] == it["motion"][n - 1]).all()
        if s == 0:
            assert not it["prev_mask"].any() and (it["prev"] == 0).all()
        else:
            assert it["prev_mask"].all()
    again = _dm(data, hop=100).dataset("val")
    assert [again.locate(i) for i in range(len(again))] == locs


def test_gap_windows_masked_or_dropped(tmp_path):
    t = make_take(600, performer="p", piece="a", seed=1)
    t.joints[300:360] = np.nan  # 60 masked frames
    t.save(tmp_path / "d" / "gappy")
    for i, q in enumerate(("b", "c")):
        make_take(600, performer="p", piece=q, seed=2 + i).save(tmp_path / "d" / f"t{q}")
    split = tmp_path / "s.json"
    split.write_text('{"train": ["a"], "val": ["b"], "test": ["c"]}')
    dm = _dm(tmp_path / "d", split_file=str(split), max_masked_fraction=0.25, window=120)
    ds = dm.dataset("train")
    valid = np.ones(600, bool)
    valid[300:360] = False
    ok = allowed_starts(valid, 120, 0.25)
    ref = [s for s in range(481) if (~valid[s : s + 120]).sum() <= 30]  # independent count
    assert ds.n_windows == len(ref) == int(ok.sum())
    for g in range(40):
        _, s = ds.locate(g)
        assert s in ref
        m = ds[g]["mask"].numpy()
        np.testing.assert_array_equal(m, valid[s : s + 120])
    assert dm.dropped_windows["train"] == 481 - len(ref)


def test_training_samples_are_a_pure_function_of_seed_and_global_sample(data):
    dm = _dm(data)
    ds = dm.dataset("train")
    a = [ds.locate(g) for g in range(64)]
    assert len(set(a)) > 50  # spread over takes and offsets
    assert len({t for t, _ in a}) == len(dm.split_take_names("train"))
    b = [_dm(data).dataset("train").locate(g) for g in range(64)]
    assert a == b
    assert a != [_dm(data, seed=1).dataset("train").locate(g) for g in range(64)]
    assert a != [_dm(data, batch_size=8).dataset("train").locate(g) for g in range(64)]  # g = b * batch_size + j


def test_one_process_draws_the_windows_it_drew_before_the_global_batch(data):
    """Recorded from the code that keyed windows by ``(seed, rank, b, j)`` with a per-rank batch: one
    process (rank 0) draws the same windows from the global batch's stream."""
    ds = _dm(data).dataset("train")
    want = [(2, 42), (4, 170), (1, 58), (1, 110), (8, 162), (8, 57), (6, 69)]
    assert [ds.locate(g) for g in (0, 1, 2, 3, 5, 13, 50)] == want
    b = next(iter(_dm(data).train_dataloader()))
    assert (b["take"].tolist(), b["start"].tolist(), b["index"].tolist()) == ([2, 4, 1, 1], [42, 170, 58, 110],
            [0, 1, 2, 3])


def _takes_of(loader, n):
    out = []
    for i, b in enumerate(loader):
        if i == n:
            break
        out.append((b["take"].tolist(), b["motion"][:, 0, 0, 0].tolist()))
    return out


def test_workers_and_set_step_give_the_same_stream(data):
    dm = _dm(data)
    ref = _takes_of(dm.train_dataloader(), 4) + _takes_of(dm.train_dataloader(), 4)  # two epochs
    assert ref[:4] != ref[4:]  # the second epoch continues the stream
    dm2 = _dm(data, num_workers=2, persistent_workers=True)
    got = _takes_of(dm2.train_dataloader(), 4)
    assert got == ref[:4]
    dm3 = _dm(data)
    dm3.set_step(6)
    assert _takes_of(dm3.train_dataloader(), 2) == ref[6:8]
    dm4 = _dm(data)
    dm4.load_state_dict({"seed": 0, "batch_size": 4, "batches_per_epoch": 4, "global_batch": 5})
    assert _takes_of(dm4.train_dataloader(), 3) == ref[5:8]
    with pytest.raises(ValueError, match="seed"):
        dm4.load_state_dict({"seed": 3, "batch_size": 4, "batches_per_epoch": 4, "global_batch": 5})


class _Recorder(L.LightningModule):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.seen: list[tuple[int, list[int], float]] = []

    def training_step(self, batch, batch_idx):
        self.seen.append((int(self.global_step), batch["take"].tolist(), float(batch["motion"].sum())))
        return (self.w - batch["motion"].mean()) ** 2

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _trainer(tmp, max_steps, **kw):
    return L.Trainer(
        max_steps=max_steps, accelerator="cpu", devices=1, logger=False, enable_progress_bar=False,
        enable_model_summary=False, default_root_dir=str(tmp), limit_val_batches=0, **kw,
    )  # fmt: skip


def test_lightning_resume_mid_epoch_sees_the_same_windows(data, tmp_path):
    full = _Recorder()
    _trainer(tmp_path / "a", 7, enable_checkpointing=False).fit(full, datamodule=_dm(data))
    assert [s for s, _, _ in full.seen] == list(range(7))  # 4 batches per epoch: crosses an epoch
    ck = L.pytorch.callbacks.ModelCheckpoint(dirpath=tmp_path / "ck", every_n_train_steps=3, save_top_k=-1)
    first = _Recorder()
    _trainer(tmp_path / "b", 3, callbacks=[ck]).fit(first, datamodule=_dm(data))
    path = next((tmp_path / "ck").glob("*step=3*.ckpt"))
    state = torch.load(path, weights_only=False)
    assert state["ViolinDataModule"]["global_batch"] == 3
    resumed = _Recorder()
    _trainer(tmp_path / "c", 7, enable_checkpointing=False).fit(resumed, datamodule=_dm(data), ckpt_path=str(path))
    assert first.seen == full.seen[:3]
    assert resumed.seen == full.seen[3:]


def test_unknown_performer_and_missing_cache(data, tmp_path):
    with pytest.raises(ValueError, match=r"take perf1_piece00: unknown performer 'perf1'"):
        _dm(data, performers=["perf0", "perfX"])
    dm = _dm(data, performers=["perf1", "perf0", "perf9"])
    assert dm.n_performers == 3
    b = next(iter(dm.val_dataloader()))
    for t, p in zip(b["take"].tolist(), b["performer"].tolist()):
        assert dm.performers[p] == dm.manifest.takes[t].performer
    cold = ViolinDataModule(str(data), cache_dir=str(tmp_path / "nocache"))
    with pytest.raises(C.PrepareError, match="no prepared cache"):
        cold.setup("fit")


def test_synthesize_when_missing(tmp_path, monkeypatch):
    import sys
    import types

    calls = []

    def fake_make_dataset(out_dir, **kw):  # stands in for the synthetic violinist
        calls.append(kw)
        return make_dataset(Path(out_dir), n_performers=1, n_pieces=3, n_frames=150)

    import violin_lightning.data.synthetic as real

    mod = types.ModuleType("violin_lightning.data.synthetic")
    mod.__dict__.update({k: v for k, v in vars(real).items() if not k.startswith("__")})  # its planners plan the guide
    mod.make_dataset = fake_make_dataset
    monkeypatch.setitem(sys.modules, "violin_lightning.data.synthetic", mod)
    import violin_lightning.data as pkg

    monkeypatch.setattr(pkg, "synthetic", mod, raising=False)
    dm = _dm(tmp_path / "syn", synthesize={"n_performers": 1, "n_pieces": 3})
    assert calls == [{"n_performers": 1, "n_pieces": 3, "fps": 60, "sample_rate": 24000}]
    assert len(dm.take_names) == 3
    _dm(tmp_path / "syn", synthesize={"n_performers": 1, "n_pieces": 3})
    assert len(calls) == 1  # takes exist: not synthesised again
