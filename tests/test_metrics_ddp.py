"""DDP: a 2-process CPU run (gloo) gives the same metric values as one process.

Each process updates the metrics with its own half of the batches; ``compute()`` sums the sum/count
states over both processes (``dist_reduce_fx="sum"``), so every process must report the values of
one process that saw everything. The halves are deliberately unequal (3 and 5 sequences, different
masks) so that a mean of per-process means would be wrong.

The spawned run is marked slow; :func:`test_merged_states_equal_one_process` checks the same
reduction in-process (states of two instances summed with ``merge_state``) in the default suite.
"""

from __future__ import annotations

import os
import socket

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from violin_lightning import skeleton as sk

WORLD = 2
P = 48


def _data():
    g = torch.Generator().manual_seed(0)
    B, F = 8, 24
    pred = 0.1 * torch.randn(B, F, sk.N_ROWS, 3, generator=g)
    target = 0.1 * torch.randn(B, F, sk.N_ROWS, 3, generator=g)
    mask = torch.rand(B, F, generator=g) > 0.2
    mask[5, 12:] = False
    midi = (torch.rand(B, F, 3, P, generator=g) > 0.9).float()
    midi_pred = torch.rand(B, F, 3, P, generator=g)
    return pred, target, mask, midi, midi_pred


def _metrics():
    from violin_lightning.metrics import ARD, DTW, L1, Jerk

    return {"l1": L1(), "l1_bow": L1(rows="bow"), "dtw": DTW(), "jerk": Jerk(fps=60.0), "ard": ARD()}


def _run(metrics, pred, target, mask, midi, midi_pred):
    for name, m in metrics.items():
        if name.startswith(("l1", "dtw")):
            m.update(pred, target, mask)
        elif name == "jerk":
            m.update(pred, mask)
        else:
            m.update(None, midi, mask, midi_pred=midi_pred)


def _worker(rank: int, port: int, out_dir: str) -> None:
    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(port)
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=WORLD)
    try:
        data = _data()
        part = slice(0, 3) if rank == 0 else slice(3, None)
        metrics = _metrics()
        _run(metrics, *(d[part] for d in data))
        vals = {k: float(m.compute()) for k, m in metrics.items()}
        torch.save(vals, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # two spawned interpreters importing torch: ~15-50 s on 2 shared cores
def test_two_process_gloo_equals_one_process(tmp_path):
    if not dist.is_available() or not dist.is_gloo_available():
        pytest.skip("torch.distributed with gloo is not available")
    single = _metrics()
    _run(single, *_data())
    ref = {k: float(m.compute()) for k, m in single.items()}
    mp.spawn(_worker, args=(_free_port(), str(tmp_path)), nprocs=WORLD, join=True)
    for rank in range(WORLD):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        assert got.keys() == ref.keys()
        for k in ref:
            assert got[k] == pytest.approx(ref[k], rel=1e-6), (rank, k)
    # The halves differ, so the test would catch a mean of per-process means.
    half = _metrics()
    _run(half, *(d[:3] for d in _data()))
    assert abs(float(half["dtw"].compute()) - ref["dtw"]) > 1e-4


def test_merged_states_equal_one_process():
    """What DDP does to sum/count states, without processes: two halves merged equal the whole."""
    single = _metrics()
    _run(single, *_data())
    a, b = _metrics(), _metrics()
    _run(a, *(d[:3] for d in _data()))
    _run(b, *(d[3:] for d in _data()))
    for k in single:
        a[k].merge_state(b[k])
        assert float(a[k].compute()) == pytest.approx(float(single[k].compute()), rel=1e-6), k
