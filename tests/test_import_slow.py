"""The importer's "Must show" numbers at full length (``make test-full``): 2-minute round trips
through markers and back, against the synthetic takes they were made from."""

from __future__ import annotations

import numpy as np
import pytest

from violin_lightning.data.importers import synthetic_markers as sm
from violin_lightning.data.importers.marker_map import MarkerMap
from violin_lightning.data.importers.recording import ImportOptions, import_recording
from violin_lightning.data.importers.roundtrip import compare, joint_valid_mask
from violin_lightning.data.score.melody import generate_melody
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


@pytest.mark.slow
@pytest.mark.parametrize("k", [0, 1, 2])
def test_two_minute_planted_offsets_within_a_frame(tmp_path, k):
    """Offsets between audio, MIDI and mocap of up to ±2 s, no sync event (correlation): recovered
    within one frame at 60 fps."""
    rng = np.random.default_rng(2000 + k)
    take = synthesize_take(generate_melody(800 + k, 120.0, name=f"al{k}"), (k * 2 + 1) % 6, 800 + k)
    ck = sm.Clocks(audio_lead_s=2.5, audio_tail_s=2.5, mocap_offset_s=float(rng.uniform(-2, 2)),
                   midi_offset_s=float(rng.uniform(-2, 2)), timecode=False)  # fmt: skip
    paths, _ = sm.write_recording(take, tmp_path / "rec", clocks=ck, seed=k)
    al = import_recording(paths["c3d"], tmp_path / "out", ImportOptions()).report["alignment"]
    assert abs(al["mocap"]["offset_s"] - ck.mocap_offset_s) < 1 / 60
    assert abs(al["midi"]["offset_s"] - ck.midi_offset_s) < 1 / 60
    assert al["mocap"]["drift_ppm"] == 0.0 and al["midi"]["drift_ppm"] == 0.0  # no drift planted, none applied


@pytest.mark.slow
def test_ten_minute_drift_within_20_percent(tmp_path):
    """A drift of 0.1 % (1000 ppm: 0.6 s over the take) on the MIDI's and the mocap's clocks."""
    take = synthesize_take(generate_melody(901, 600.0, name="drift"), 2, 901)
    assert take.duration >= 600.0
    ck = sm.Clocks(audio_lead_s=2.5, audio_tail_s=2.5, mocap_offset_s=0.8, mocap_drift=1e-3, midi_offset_s=-1.3,
                   midi_drift=-1e-3, timecode=False)  # fmt: skip
    paths, _ = sm.write_recording(take, tmp_path / "rec", clocks=ck, seed=5)
    res = import_recording(paths["c3d"], tmp_path / "out", ImportOptions())
    al = res.report["alignment"]
    for clock, planted in (("mocap", ck.mocap_drift), ("midi", ck.midi_drift)):
        assert abs(al[clock]["drift_ppm"] * 1e-6 - planted) < 0.2 * abs(planted), (clock, al[clock])
    assert abs(al["mocap"]["offset_s"] - ck.mocap_offset_s) < 1 / 60
    assert abs(al["midi"]["offset_s"] - ck.midi_offset_s) < 1 / 60
