"""make demo's digests: the weights of a checkpoint without its paths, and a table without its timings."""

from __future__ import annotations

import json

import numpy as np
import torch

from violin_lightning.checkpoints import state_dict_digest
from violin_lightning.commands.demo import DIGESTS, table_digest, write_digests


def _ckpt(path, w: torch.Tensor, run_dir: str):
    torch.save({"state_dict": {"net.w": w, "net.step": torch.tensor(3)}, "hyper_parameters": {"a_checkpoint": run_dir},
                "global_step": 3}, path)  # fmt: skip
    return path


def test_the_state_dict_digest_is_of_the_weights_alone(tmp_path):
    w = torch.randn(4, 5)
    a = state_dict_digest(_ckpt(tmp_path / "a.ckpt", w, "/clone1/runs/a/latest.ckpt"))
    b = state_dict_digest(_ckpt(tmp_path / "b.ckpt", w.clone(), "/clone2/runs/a/latest.ckpt"))
    nudged = w.clone()
    nudged[2, 3] = float(np.nextafter(np.float32(w[2, 3]), np.float32(np.inf)))  # one ulp
    c = state_dict_digest(_ckpt(tmp_path / "c.ckpt", nudged, "/clone1/runs/a/latest.ckpt"))
    assert a == b and a != c and len(a) == 64
    assert (tmp_path / "a.ckpt").read_bytes() != (tmp_path / "b.ckpt").read_bytes()  # the files differ


TABLE = """| method | L1 | s/window | note F1 |
|---|---|---|---|
| M | 0.0303 | 0.25 | 0.078 |
| Ground truth | – | – | 0.769 |
"""


def test_the_table_digest_leaves_out_the_timing_and_nothing_else():
    base = table_digest(TABLE)
    assert table_digest(TABLE.replace("0.25", "0.31")) == base
    assert table_digest(TABLE.replace("0.0303", "0.0304")) != base
    assert table_digest(TABLE.replace("0.769", "0.770")) != base


def test_write_digests_covers_every_checkpoint_and_the_table(tmp_path):
    runs = tmp_path / "runs"
    sweep = runs / "m" / "ablate" / "2026"
    for p in (runs / "a" / "latest.ckpt", runs / "a" / "judge.ckpt", runs / "t" / "latest.ckpt",
              runs / "m" / "phase1-end.ckpt",
              sweep / "lambda_ard_0" / "checkpoints" / "last.ckpt",
              sweep / "lambda_ard_1.0" / "checkpoints" / "last.ckpt"):  # fmt: skip
        p.parent.mkdir(parents=True, exist_ok=True)
        _ckpt(p, torch.full((2,), float(len(str(p)))), str(p))
    (sweep / "table.md").write_text(TABLE)
    got = write_digests(runs, sweep / "table.md")
    assert sorted(got) == ["a", "judge_a", "m_lambda_ard_0", "m_lambda_ard_1.0", "m_phase1_end", "t", "table"]
    assert json.loads((runs / DIGESTS).read_text()) == got
    assert got["a"] == state_dict_digest(runs / "a" / "latest.ckpt") and got["table"] == table_digest(TABLE)
