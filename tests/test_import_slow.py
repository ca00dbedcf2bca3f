"""The importer's "Must show" numbers at full length (``make test-full``): 2-minute round trips
through markers and back, against the synthetic takes they were made from."""

from __future__ import annotations

import numpy as np
import pytest

from violin_lightning.data.importers import synthetic_markers as sm
from violin_lightning.data.importers.marker_map import MarkerMap
from violin_lightning.data.importers.recording import ImportOptions, import_recording
from violin_lightning.data.importers.roundtrip import compare, joint_valid_mask
from violin_lightning.data.scores import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.data.take import Take

pytest.importorskip("ezc3d")


@pytest.mark.slow
@pytest.mark.parametrize("performer", [0, 3, 5])
def test_two_minute_round_trip(tmp_path, performer):
    take = synthesize_take(generate_melody(700 + performer, 120.0, name=f"rt{performer}"), performer, 700 + performer)
    assert take.duration >= 120.0
    paths, deg = sm.write_recording(take, tmp_path / "rec", noise_mm=1.0, occluded_fraction=0.1, seed=performer)
    assert len(deg.occluded) == 9 and all(5 <= e - s <= 30 for r in deg.occluded.values() for s, e in r[:-1])
    res = import_recording(paths["c3d"], tmp_path / "out", ImportOptions())
    imp = Take.load(res.take_dir)
    labels = sm.marker_labels()
    c = compare(take, imp, joint_valid_mask(MarkerMap.load(), labels, deg.missing_mask(labels, take.n_frames)))
    assert c["joints_mm"]["mean"] < 2.0
    assert c["violin"]["rotation_deg"]["mean"] < 0.5
    assert c["violin"]["translation_mm"]["mean"] < 1.0
    assert c["bow"]["translation_mm"]["mean"] < 1.0
    assert c["bow"]["about_stick_deg"]["mean"] < 1.0
    assert c["bow"]["about_y_deg"]["mean"] < 0.5 and c["bow"]["about_z_deg"]["mean"] < 0.5
    assert abs(c["note_f1"]["difference"]) <= 0.03
    # Gaps are left as gaps: frames where a needed marker was missing for longer than max_gap_frames.
    assert res.report["take_gaps"]["masked_frames"] > 0 and np.isnan(imp.joints).any()
