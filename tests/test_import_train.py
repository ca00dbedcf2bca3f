"""``data=takes`` trains A and M on imported takes (the smoke experiment's sizes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.conftest import compose_config
from violin_lightning.data.importers.synthetic_markers import write_recordings
from violin_lightning.data.take import Take, find_takes

pytest.importorskip("ezc3d")


def test_data_takes_trains_a_and_m_on_imported_takes(tmp_path, smoke_dataset):
    from violin_lightning.data.importers.cli import main as violin_import
    from violin_lightning.train import train

    # The smoke dataset (2 performers x 4 pieces x 6 s at 30 fps) as marker recordings, imported at 30 fps.
    rec = tmp_path / "recordings"
    write_recordings(find_takes(smoke_dataset), rec, formats=("c3d",), noise_mm=1.0, occluded_fraction=0.1)
    imported = tmp_path / "imported"
    assert violin_import([str(rec), "--out", str(imported), "--fps", "30", "-q"]) == 0
    takes = find_takes(imported)
    assert len(takes) == 8
    for d in takes:
        t = Take.load(d)
        assert t.fps == 30 and t.source.startswith("import:") and (d / "import_report.txt").is_file()
    # Gaps are present (occlusion) and the data pipeline masks or fills them.
    assert any(np.isnan(Take.load(d).joints).any() for d in takes)

    common = ["data=takes", f"data.data_dir={imported}", f"paths.cache_dir={tmp_path}/cache"]
    cfg_a = compose_config("train_a", tmp_path, [*common, f"paths.output_dir={tmp_path}/run_a"])
    assert cfg_a.data.data_dir == str(imported)
    out_a = train(cfg_a)
    assert (tmp_path / "runs" / "a" / "latest.ckpt").exists()
    assert math.isfinite(out_a["train/loss"])
    cfg_m = compose_config(
        "train_m", tmp_path,
        [*common, f"paths.output_dir={tmp_path}/run_m", "model.compute_ard=true", "model.lambda_ard=1.0"],
    )  # fmt: skip
    out_m = train(cfg_m)
    assert (tmp_path / "runs" / "m" / "latest.ckpt").exists()
    assert math.isfinite(out_m["train/loss"])
    # Nothing was synthesised into the imported folder.
    assert len(find_takes(imported)) == 8
