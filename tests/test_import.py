"""The importer, part 1: C3D and TRC markers -> takes, through the marker map and rigid fits.

Ground truth is the synthetic take the markers were made from (``synthetic_markers``); every
number is compared with that take, not with a stored result.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data import cache
from violin_lightning.data.importers import markers as mk
from violin_lightning.data.importers import synthetic_markers as sm
from violin_lightning.data.importers.marker_map import MarkerMap
from violin_lightning.data.importers.recording import ImportOptions, import_recording
from violin_lightning.data.importers.roundtrip import compare, joint_valid_mask
from violin_lightning.data.score.melody import generate_melody
from violin_lightning.data.synthetic import synthesize_take
from violin_lightning.data.take import Take
from violin_lightning.errors import RecordingError

pytest.importorskip("ezc3d")


@pytest.fixture(scope="module")
def take20() -> Take:
    """A 20 s synthetic take (with audio), the ground truth of the small round trips."""
    return synthesize_take(generate_melody(21, 20.0, name="m21"), 3, 21, fps=60)


@pytest.fixture(scope="module")
def mmap() -> MarkerMap:
    return MarkerMap.load()


def _nothing_written(out: Path, name: str) -> None:
    assert not (out / name).exists()
    if out.exists():
        assert [p.name for p in out.iterdir()] == []  # no half-written take, no temporary folder


# --- geometry.kabsch with missing markers -----------------------------------------------------------


def test_kabsch_leaves_missing_markers_out():
    rng = np.random.default_rng(3)
    T = np.array(list(sm.VIOLIN_TEMPLATE.values()))
    R = geometry.rotation_z(rng.uniform(-3, 3, 50)) @ geometry.rotation_x(rng.uniform(-1, 1, 50))
    pose = geometry.make_pose(R, rng.normal(0, 0.3, (50, 3)))
    X = geometry.points_to_world(np.broadcast_to(T, (50, 5, 3)), pose) + rng.normal(0, 5e-4, (50, 5, 3))
    Xm = X.copy()
    Xm[:, 1] = np.nan  # one marker missing in every frame
    Xm[10:20, 3] = np.nan  # and another in some
    fit, rms = geometry.kabsch(Xm, T)
    # Independent reference: the plain fit on the markers that are present.
    ref_a, rms_a = geometry.kabsch(X[:10][:, [0, 2, 3, 4]], T[[0, 2, 3, 4]])
    ref_b, rms_b = geometry.kabsch(X[10:20][:, [0, 2, 4]], T[[0, 2, 4]])
    np.testing.assert_allclose(fit[:10], ref_a, atol=1e-12)
    np.testing.assert_allclose(fit[10:20], ref_b, atol=1e-12)
    np.testing.assert_allclose(rms[:10], rms_a, atol=1e-12)
    # Zero weights are the same as NaN; fewer than 3 markers is a NaN pose.
    w = np.ones((50, 5))
    w[:, 1] = 0
    w[10:20, 3] = 0
    fit_w, _ = geometry.kabsch(np.where(np.isnan(Xm), 0.0, Xm), T, weights=w)
    np.testing.assert_allclose(fit_w, fit, atol=1e-12)
    Xm[30, [0, 2, 3]] = np.nan
    fit, rms = geometry.kabsch(Xm, T)
    assert np.isnan(fit[30]).all() and np.isnan(rms[30]) and np.isfinite(fit[31]).all()


# --- readers and writers ----------------------------------------------------------------------------


def test_c3d_and_trc_write_and_read_back(tmp_path):
    rng = np.random.default_rng(0)
    labels = ["A", "B", "C"]
    P = rng.normal(0, 0.5, (40, 3, 3))
    P[5:9, 1] = np.nan
    c = mk.read_c3d(mk.write_c3d(tmp_path / "x.c3d", labels, P, 120.0, subject="p7"))
    assert c.labels == labels and c.fps == 120.0 and c.units == "mm" and c.up == "+z" and c.subject == "p7"
    np.testing.assert_allclose(c.points, P, atol=1e-6)  # float32 in the file: well under a micrometre
    # TRC: written with +y up (OpenSim's convention, which TRC does not record): --up +y gets it back.
    path = mk.write_trc(tmp_path / "x.trc", labels, P, 120.0, up="+y")
    t = mk.read_trc(path, up="+y")
    assert t.labels == labels and t.fps == 120.0 and t.up_from == "default"
    np.testing.assert_allclose(t.points, P, atol=1e-6, equal_nan=True)
    # Read as z up, the axes are turned: y of the file is up in our world.
    wrong = mk.read_trc(path, up="+z")
    np.testing.assert_allclose(wrong.points[:, 0, 1], P[:, 0, 2], atol=1e-6)
    # A unit the file declares wins; metres in the file are read as metres.
    text = path.read_text().replace("\tmm\t", "\tm\t")
    (tmp_path / "m.trc").write_text(text)
    np.testing.assert_allclose(mk.read_trc(tmp_path / "m.trc", up="+y").points, P * 1000.0, atol=1e-3, equal_nan=True)


def test_up_rotation_is_proper_and_maps_up_to_z():
    for axis in ("+x", "-x", "+y", "-y", "+z", "-z"):
        R = mk.up_rotation(axis, "f")
        assert np.isclose(np.linalg.det(R), 1.0)
        i, s = mk.parse_axis(axis, "f")
        np.testing.assert_allclose(R @ (s * np.eye(3)[i]), [0, 0, 1], atol=1e-12)


# --- the round trip ---------------------------------------------------------------------------------


def test_noise_free_markers_give_the_take_back(tmp_path, take20, mmap):
    """No noise, no gaps, the map's templates: every joint within 0.01 mm except the palm points
    (offsets measured on the synthetic hands; the right hand flexes on the bow), poses exact."""
    paths, _ = sm.write_recording(take20, tmp_path / "rec", noise_mm=0.0, occluded_fraction=0.0, static=False)
    res = import_recording(paths["c3d"], tmp_path / "out", ImportOptions())
    imp = Take.load(res.take_dir)
    err = np.linalg.norm(imp.joints - take20.joints, axis=-1) * 1e3
    palm = [sk.JOINT_INDEX[f"{s}_{p}"] for s in "lr" for p in ("palm_index_base", "palm_little_base", "palm_centre")]
    rest = [i for i in range(sk.J) if i not in palm]
    assert err[:, rest].max() < 0.01
    assert err[:, palm].max() < 2.5 and err[:, palm].mean() < 1.0
    np.testing.assert_allclose(imp.violin, take20.violin, atol=2e-6)
    np.testing.assert_allclose(imp.bow, take20.bow, atol=2e-6)
    import soundfile as sf

    np.testing.assert_array_equal(imp.audio, sf.read(paths["audio"], dtype="float32")[0])  # samples untouched
    np.testing.assert_allclose(imp.audio, take20.audio, atol=1e-4)
    assert [n.pitch for n in imp.midi.instruments[0].notes] == [n.pitch for n in take20.midi.instruments[0].notes]


def test_round_trip_with_noise_and_occlusion(tmp_path, take20, mmap):
    """The round trip on a 20 s take (the 2-minute ones are in test_import_slow.py):
    1 mm noise, gaps of 5-30 frames on 10 % of the markers, C3D and TRC."""
    paths, deg = sm.write_recording(take20, tmp_path / "rec", formats=("c3d", "trc"), noise_mm=1.0, seed=4)
    assert len(deg.occluded) == round(0.1 * len(sm.marker_labels())) == 9
    assert all(5 <= e - s <= 30 for runs in deg.occluded.values() for s, e in runs[:-1])
    res = import_recording(paths["c3d"], tmp_path / "out", ImportOptions())
    imp = Take.load(res.take_dir)
    labels = sm.marker_labels()
    valid = joint_valid_mask(mmap, labels, deg.missing_mask(labels, take20.n_frames))
    c = compare(take20, imp, valid)
    assert c["joints_mm"]["mean"] < 2.0
    assert c["violin"]["rotation_deg"]["mean"] < 0.5 and c["violin"]["translation_mm"]["mean"] < 1.0
    assert c["bow"]["translation_mm"]["mean"] < 1.0
    assert c["bow"]["about_stick_deg"]["mean"] < 1.0
    assert c["bow"]["about_y_deg"]["mean"] < 0.5 and c["bow"]["about_z_deg"]["mean"] < 0.5
    assert abs(c["note_f1"]["difference"]) <= 0.03
    # Where markers were missing the joints are gaps (NaN), never silently wrong.
    assert np.isnan(imp.joints[~valid]).any()
    # The C3D carries a timecode (so does the audio): the mocap clock is the audio's exactly.
    assert res.report["alignment"]["mocap"]["method"] == "timecode"
    assert res.report["alignment"]["mocap"]["offset_s"] == 0.0
    # TRC gives the same take (its numbers are rounded to 0.1 micrometre); it has no timecode, so
    # its clock is given, as the C3D's timecode gave it.
    res_t = import_recording(paths["trc"], tmp_path / "out", ImportOptions(name="trc", up="+y", offset_mocap=0.0))
    np.testing.assert_allclose(Take.load(res_t.take_dir).joints, imp.joints, atol=2e-6)
    # The report is in the take and in meta.json; the per-frame residuals next to it.
    assert (res.take_dir / "import_report.txt").read_text() == res.text
    r = np.load(res.take_dir / "import_residuals.npz")
    assert r["violin_rms_mm"].shape == (imp.n_frames,) and r["bow_markers"].max() == 4
    rep_v = res.report["rigid"]["violin"]["rms_mm"]
    assert np.nanmedian(r["violin_rms_mm"]) == pytest.approx(rep_v["median"], abs=1e-3)
    assert 0.3 < rep_v["median"] < 1.5  # 1 mm RMS noise on 5 markers, 9 of 15 degrees of freedom left
    meta = json.loads((res.take_dir / "meta.json").read_text())
    assert meta["extra"]["import"]["take_gaps"]["frames"] == res.report["take_gaps"]["frames"]


def test_gaps_follow_the_pipeline_rules(tmp_path, take20, mmap):
    """A marker gap of up to max_gap_frames is filled (the joint is finite and close); a longer one
    leaves exactly its frames NaN in the joints that need the marker, and the cache masks them."""
    labels, P = sm.marker_positions(take20)
    k = labels.index("LKNE")
    P[100:110, k] = np.nan  # 10 frames: filled
    P[300:330, k] = np.nan  # 30 frames: a gap
    P[500:560, labels.index("RFHD")] = np.nan  # a head-band marker: the head frame is a rigid cluster
    rec = tmp_path / "rec"
    sm.write_recording(take20, rec, noise_mm=0.0, occluded_fraction=0.0, static=False)
    mk.write_c3d(rec / f"{take20.name}.c3d", labels, P, 60.0)
    res = import_recording(rec / f"{take20.name}.c3d", tmp_path / "out",
                           ImportOptions(max_gap_frames=12, offset_mocap=0.0))
    imp = Take.load(res.take_dir)
    knee = imp.joints[:, sk.JOINT_INDEX["l_knee"]]
    assert np.isfinite(knee[100:110]).all()
    assert np.abs(knee[100:110] - take20.joints[100:110, sk.JOINT_INDEX["l_knee"]]).max() < 1e-4
    bad = np.flatnonzero(np.isnan(imp.joints).any((1, 2)))
    assert bad.tolist() == list(range(300, 330))
    for j in ("head", "head_top"):  # fitted on the 3 band markers left
        i = sk.JOINT_INDEX[j]
        assert np.abs(imp.joints[500:560, i] - take20.joints[500:560, i]).max() < 1e-4
    # The report agrees with the data pipeline's own gap handling of the saved take.
    _, _, _, valid, rep = cache.fill_gaps(imp.joints, imp.violin, imp.bow, 12)
    assert rep["masked_frames"] == res.report["take_gaps"]["masked_frames"] == 30
    assert (~valid).sum() == 30
    assert res.report["marker_gaps"]["LKNE"] == {"runs": 2, "frames": 40, "filled_runs": 1, "longest": 30}


def test_static_trial_calibrates_the_templates(tmp_path, take20, mmap):
    paths, _ = sm.write_recording(take20, tmp_path / "rec", noise_mm=1.0, occluded_fraction=0.0)
    res = import_recording(paths["c3d"], tmp_path / "out", ImportOptions())
    assert "calibrated" in res.report["templates"]["violin"]["template"]
    # Calibrated from 2 s of 1 mm noise: within half a millimetre of the layout the markers were placed by.
    assert res.report["templates"]["violin"]["differs_from_map_mm"] < 0.5
    assert res.report["templates"]["bow"]["differs_from_map_mm"] < 0.8


# --- bad input: one clear error, nothing written -----------------------------------------------------


@pytest.fixture
def recording(tmp_path, take20):
    paths, _ = sm.write_recording(take20, tmp_path / "rec", noise_mm=0.5, occluded_fraction=0.0, formats=("c3d", "trc"))
    return paths


def _rewrite_c3d(paths, edit):
    md = mk.read_c3d(paths["c3d"])
    labels, P = edit(list(md.labels), md.points.copy())
    mk.write_c3d(paths["c3d"], labels, P, md.fps)


def _import_error(paths, tmp_path, fmt="c3d", out="out", **kw) -> str:
    out = tmp_path / out
    with pytest.raises(RecordingError) as e:
        import_recording(paths[fmt], out, ImportOptions(**kw))
    _nothing_written(out, kw.get("name") or paths[fmt].stem)
    return str(e.value)


def test_error_label_the_file_lacks(recording, tmp_path):
    _rewrite_c3d(recording, lambda L, P: ([("LKNX" if x == "LKNE" else x) for x in L], P))
    msg = _import_error(recording, tmp_path)
    assert str(recording["c3d"]) in msg and "'LKNE'" in msg and "l_knee" in msg and "did you mean" in msg


def test_error_all_nan_markers_for_a_joint(recording, tmp_path):
    def edit(L, P):
        P[:, L.index("RELM")] = np.nan
        return L, P

    _rewrite_c3d(recording, edit)
    msg = _import_error(recording, tmp_path)
    assert str(recording["c3d"]) in msg and "r_elbow" in msg and "RELM" in msg and "every frame" in msg


def test_error_fewer_than_3_violin_markers(recording, tmp_path):
    def edit(L, P):
        P[:, [L.index("VSCR"), L.index("VUBG")]] = np.nan
        P[::2, L.index("VEND")] = np.nan
        P[1::2, L.index("VLBE")] = np.nan
        return L, P

    _rewrite_c3d(recording, edit)
    msg = _import_error(recording, tmp_path, use_static=False)
    assert str(recording["c3d"]) in msg and "violin" in msg and "fewer than 3" in msg and "VSCR" in msg


def test_error_map_that_does_not_parse(recording, tmp_path):
    bad = tmp_path / "bad_map.yaml"
    bad.write_text("joints:\n  pelvis: {mean: [SACR]\n  l_hip: {mean: [LASI]}\n")
    msg = _import_error(recording, tmp_path, marker_map=bad)
    assert str(bad) in msg and "does not parse" in msg and "line" in msg
    # A map that parses but misses joints is refused too, naming them.
    half = tmp_path / "half_map.yaml"
    half.write_text("joints:\n  pelvis: {mean: [SACR]}\nrigid: {}\n")
    msg = _import_error(recording, tmp_path, marker_map=half)
    assert str(half) in msg and "have no rule" in msg and "spine1" in msg


def test_error_non_rigid_marker_set(recording, tmp_path):
    def edit(L, P):
        i, j = L.index("BSTT"), L.index("RIN4")  # the tip marker's label on a fingertip marker
        P[:, i] = P[:, j]
        return L, P

    _rewrite_c3d(recording, edit)
    msg = _import_error(recording, tmp_path, use_static=False)
    assert str(recording["c3d"]) in msg and "bow" in msg and "rigidly" in msg and "BSTT" in msg and "threshold" in msg


def test_error_undeclared_unit(recording, tmp_path):
    text = recording["trc"].read_text().replace("\tmm\t", "\t\t", 1)
    recording["trc"].write_text(text)
    msg = _import_error(recording, tmp_path, fmt="trc", up="+y")
    assert str(recording["trc"]) in msg and "units" in msg and "--units" in msg
    # Declared on the command line (or in the map), it imports.
    res = import_recording(recording["trc"], tmp_path / "out", ImportOptions(up="+y", units="mm"))
    assert res.report["marker_file"]["units"] == "mm (given)"  # --units: given (a map's units: would be "default")
    # The up axis of a TRC is never in the file: without --up or a map's `up:` it is an error too.
    msg = _import_error(recording, tmp_path, fmt="trc", units="mm", out="out2")
    assert "up axis" in msg and "--up" in msg


def test_error_c3d_with_no_points(recording, tmp_path):
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [60]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [600]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["EMG1"]
    c["data"]["points"] = np.zeros((4, 0, 100))
    c["data"]["analogs"] = np.zeros((1, 1, 1000))
    c.write(str(recording["c3d"]))
    msg = _import_error(recording, tmp_path)
    assert str(recording["c3d"]) in msg and "no points" in msg


def test_error_trc_with_a_ragged_row(recording, tmp_path):
    lines = recording["trc"].read_text().splitlines()
    lines[10] = "\t".join(lines[10].split("\t")[:-4])
    recording["trc"].write_text("\n".join(lines) + "\n")
    msg = _import_error(recording, tmp_path, fmt="trc", up="+y")
    assert str(recording["trc"]) in msg and "ragged row at line 11" in msg


# --- the command line -------------------------------------------------------------------------------


def test_cli_imports_a_folder_and_reports_errors(tmp_path, take20, capsys):
    from violin_lightning.commands.import_recordings import main

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "--max-gap-frames" in capsys.readouterr().out
    sm.write_recording(take20, tmp_path / "rec", noise_mm=0.5, occluded_fraction=0.0)
    assert main([str(tmp_path / "rec"), "--out", str(tmp_path / "takes"), "-q"]) == 0
    assert Take.load(tmp_path / "takes" / take20.name).performer == take20.performer
    # A second run refuses to overwrite, naming the take and the option.
    assert main([str(tmp_path / "rec"), "--out", str(tmp_path / "takes"), "-q"]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "takes" / take20.name) in err and "--overwrite" in err
    assert main([str(tmp_path / "nowhere.c3d")]) == 2
    assert "nowhere.c3d: does not exist" in capsys.readouterr().err


# --- the pieces --------------------------------------------------------------------------------------


def test_gap_fill_and_lowpass_against_references():
    from scipy import signal

    from violin_lightning.data.importers import processing as pr

    t = np.arange(200, dtype=np.float64)
    P = np.stack([0.01 * t, 1e-4 * t**2 - 3e-7 * t**3, np.sin(t / 30.0)], -1)[:, None, :].repeat(2, 1)
    P[50:60, 0] = np.nan  # filled: a cubic is reproduced exactly in its first two coordinates
    P[100:130, 0] = np.nan  # longer than max_gap: left
    P[0:3, 1] = np.nan  # at the start: left
    Q, was, runs = pr.fill_gaps(P, max_gap=12)
    truth = np.stack([0.01 * t, 1e-4 * t**2 - 3e-7 * t**3], -1)
    np.testing.assert_allclose(Q[50:60, 0, :2], truth[50:60], atol=1e-9)
    assert np.isnan(Q[100:130, 0]).all() and np.isnan(Q[0:3, 1]).all() and was[50:60, 0].all()
    assert [r[:3] for r in runs[0]] == [(50, 60, True), (100, 130, False)]
    assert [r[:3] for r in runs[1]] == [(0, 3, False)] and all(r[3] is None for r in runs[0] + runs[1])
    # The low-pass filters each run of present samples on its own (scipy's sosfiltfilt per run).
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 1, 3))
    X[140:150] = np.nan
    Y = pr.lowpass(X, 60.0, 8.0)
    sos = signal.butter(2, 8.0 / 30.0, output="sos")
    np.testing.assert_allclose(Y[:140], signal.sosfiltfilt(sos, X[:140], axis=0), atol=1e-12)
    np.testing.assert_allclose(Y[150:], signal.sosfiltfilt(sos, X[150:], axis=0), atol=1e-12)
    assert np.isnan(Y[140:150]).all()


def test_copy_kind_and_a_bvh_map_given_as_marker_map(tmp_path, take20):
    import yaml

    from violin_lightning.data.importers.marker_map import MAP_DIR

    raw = yaml.safe_load((MAP_DIR / "vl_fullbody_hands.yaml").read_text())
    raw["joints"]["pelvis"] = {"copy": "PELV"}  # a point the recording software solved
    mp = tmp_path / "copy_map.yaml"
    mp.write_text(yaml.safe_dump(raw))
    labels, P = sm.marker_positions(take20)
    labels.append("PELV")
    P = np.concatenate([P, take20.joints[:, None, sk.JOINT_INDEX["pelvis"]]], 1)
    rec = tmp_path / "rec"
    sm.write_recording(take20, rec, noise_mm=0.0, occluded_fraction=0.0, static=False)
    mk.write_c3d(rec / f"{take20.name}.c3d", labels, P, 60.0)
    res = import_recording(rec / f"{take20.name}.c3d", tmp_path / "out", ImportOptions(marker_map=mp, offset_mocap=0.0))
    got = Take.load(res.take_dir).joints[:, sk.JOINT_INDEX["pelvis"]]
    np.testing.assert_allclose(got, take20.joints[:, sk.JOINT_INDEX["pelvis"]], atol=2e-6)
    with pytest.raises(RecordingError, match="this is a BVH map"):
        import_recording(rec / f"{take20.name}.c3d", tmp_path / "out2", ImportOptions(marker_map="bvh_mixamo"))


def test_find_recordings_one_per_name(tmp_path, capsys):
    from violin_lightning.commands.import_recordings import find_recordings

    for name in ("a.c3d", "a.trc", "a_static.c3d", "b.trc", "c.bvh", "c_instruments.c3d", "notes.txt"):
        (tmp_path / name).write_text("")
    got = find_recordings([tmp_path])
    assert [p.name for p in got] == ["a.c3d", "b.trc", "c.bvh"]
    assert "a.trc skipped" in capsys.readouterr().err
    with pytest.raises(RecordingError, match="no recordings"):
        find_recordings([tmp_path / "empty"] if (tmp_path / "empty").mkdir() is None else [])


def test_a_marker_file_cut_short_is_read_with_a_warning_that_names_both_lengths(tmp_path):
    """A C3D cut to 85 % of its bytes (ezc3d reads the frames that are left and reports them as the
    whole) and a TRC cut at a row boundary: the header's frame count against the frames found."""
    import warnings

    from violin_lightning.data.importers.markers import read_c3d, read_trc, write_c3d, write_trc
    from violin_lightning.errors import RecordingWarning

    pts = np.random.default_rng(0).normal(size=(200, 5, 3))
    labels = [f"m{i}" for i in range(5)]
    full_c3d, full_trc = write_c3d(tmp_path / "a.c3d", labels, pts, 100.0), write_trc(tmp_path / "a.trc", labels, pts,
            100.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_c3d(full_c3d).points.shape[0] == 200 and read_trc(full_trc, up="+z").points.shape[0] == 200
    data = full_c3d.read_bytes()
    (tmp_path / "cut.c3d").write_bytes(data[: int(len(data) * 0.85)])
    with pytest.warns(RecordingWarning, match=r"C3D header declares 200 frames but the file holds 1\d\d "):
        n = read_c3d(tmp_path / "cut.c3d").points.shape[0]
    assert 150 < n < 200
    lines = full_trc.read_text().splitlines(keepends=True)
    (tmp_path / "cut.trc").write_text("".join(lines[:-30]))
    with pytest.warns(RecordingWarning,
                      match=r"TRC header declares 200 frames but the file holds 170 \(1\.70 of 2\.00 s"):
        assert read_trc(tmp_path / "cut.trc", up="+z").points.shape[0] == 170


def test_an_instrument_marker_missing_in_every_frame(recording, tmp_path):
    """The bow's frog marker missing throughout leaves three stick markers almost on a line: the bow's
    roll is not determined, an error that says so. The violin's scroll marker missing throughout leaves
    four markers spread over its body: fitted, with a warning that bounds the rotation error."""
    from violin_lightning.errors import RecordingWarning

    md = mk.read_c3d(recording["c3d"])

    def without(label):
        P = md.points.copy()
        P[:, md.labels.index(label)] = np.nan
        mk.write_c3d(recording["c3d"], list(md.labels), P, md.fps)

    without("BFRG")
    msg = _import_error(recording, tmp_path, use_static=False)
    assert "bow: marker(s) BFRG are missing in every frame" in msg and "lie almost on a line" in msg, msg
    deg = float(msg.split("to ")[1].split(" degrees")[0])
    assert deg == 24  # 1 mm / sqrt(λ_min) of the three stick markers' template: 23.7°
    without("VSCR")
    with pytest.warns(RecordingWarning,
                      match=r"violin: marker\(s\) VSCR are missing in every frame; its pose is fitted on "
                                              r"VUBG, VUBE, VLBE, VEND, which fix its rotation to about "
                                              r"\d\.\d degrees per mm"):
        res = import_recording(recording["c3d"], tmp_path / "out_v", ImportOptions(use_static=False))
    assert res.take_dir.is_dir()


def test_metres_written_as_millimetres_get_the_units_named_and_units_overrides_the_file(recording, tmp_path):
    """A C3D whose numbers are metres but whose POINT:UNITS says mm: the rigid fit fails, and the message
    suggests --units m (not a larger residual threshold); --units m then imports it at its true size."""
    md = mk.read_c3d(recording["c3d"])
    mk.write_c3d(recording["c3d"], list(md.labels), md.points, md.fps)  # the same writer for both imports
    ref = import_recording(recording["c3d"], tmp_path / "out_ref", ImportOptions(use_static=False))
    mk.write_c3d(recording["c3d"], list(md.labels), md.points / 1000.0, md.fps)  # the file's numbers: metres, "mm"
    msg = _import_error(recording, tmp_path, use_static=False)
    assert "do not move rigidly" in msg and "the file is in metres, not millimetres? try --units m" in msg, msg
    res = import_recording(recording["c3d"], tmp_path / "out_m", ImportOptions(use_static=False, units="m"))
    assert res.report["marker_file"]["units"] == "m (given, over the file's mm)"
    a, b = Take.load(res.take_dir).joints, Take.load(ref.take_dir).joints
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_a_y_up_file_turned_about_x_faces_forward_detected_or_given(recording, take20, tmp_path):
    """A TRC whose y is up and whose performer faces its -z (the z-up world turned about x): read with --up +y
    alone it would face our -x. The heading is detected from the pelvis and turned onto +y by a multiple of
    90 degrees, and --forward -z gives the same take; a file that faces +y already is not turned."""
    md = mk.read_c3d(recording["c3d"])
    x, y, z = np.moveaxis(md.points, -1, 0)
    mk.write_trc(recording["trc"], list(md.labels), np.stack([x, z, -y], -1), md.fps, up="+z")  # file y up, -z ahead
    ref = import_recording(recording["c3d"], tmp_path / "out", ImportOptions(use_static=False, offset_mocap=0.0))
    assert ref.report["marker_file"]["forward"].startswith("+y (detected from the pelvis, 0 degrees off it; not turned")
    want = Take.load(ref.take_dir)
    for name, forward in (("detected", None), ("given", "-z")):
        res = import_recording(recording["trc"], tmp_path / "out", ImportOptions(
            name=name, up="+y", forward=forward, use_static=False, offset_mocap=0.0))  # fmt: skip
        got = Take.load(res.take_dir)
        assert res.report["marker_file"]["forward"].startswith("-z (detected" if forward is None else "-z (given")
        np.testing.assert_allclose(got.joints, want.joints, atol=2e-6)  # the TRC's 0.1 micrometre rounding
        np.testing.assert_allclose(got.violin, want.violin, atol=2e-5)
        np.testing.assert_allclose(got.bow, want.bow, atol=2e-5)
        forward_axis = geometry.pelvis_frame(got.joints.astype(np.float64))[:, :3, 1]
        assert float(np.median(forward_axis[:, 1])) > 0.9  # faces +y
    msg = _import_error(recording, tmp_path, fmt="trc", out="out_bad", up="+y", forward="+y", offset_mocap=0.0)
    assert "forward axis '+y' lies along the up axis '+y'" in msg, msg


def test_a_gap_fill_over_the_fill_error_bound_is_masked_not_passed_off_as_measured(tmp_path, take20):
    """Two 12-frame gaps: the left knee's, where the leg is still, is filled within 0.1 mm; the right wrist's,
    at the 12 frames where a cubic misses the truth most (a bow change), is estimated over 10 mm, left out, and
    its take frames are widened to max_gap_frames + 1 so that the cache masks them instead of interpolating."""
    from violin_lightning.data.importers import processing as pr

    labels, P = sm.marker_positions(take20)
    k, q = labels.index("RWRA"), labels.index("LKNE")
    F, L = P.shape[0], 12
    worst, s_fast = 0.0, 0
    for s in range(60, F - 60, 3):  # where the fill of the true trajectory is worst
        Q = P[:, k : k + 1].copy()
        Q[s : s + L] = np.nan
        err = np.linalg.norm(pr.fill_gaps(Q, L)[0][s : s + L, 0] - P[s : s + L, k], axis=-1).max()
        worst, s_fast = max((worst, s_fast), (err, s))
    assert worst > 0.05  # a cubic across it is over 50 mm off
    s_still = 150 if abs(s_fast - 150) > 60 else 900
    P[s_fast : s_fast + L, k] = np.nan
    P[s_still : s_still + L, q] = np.nan
    rec = tmp_path / "rec"
    sm.write_recording(take20, rec, noise_mm=0.0, occluded_fraction=0.0, static=False)
    mk.write_c3d(rec / f"{take20.name}.c3d", labels, P, 60.0)
    res = import_recording(rec / f"{take20.name}.c3d", tmp_path / "out", ImportOptions(offset_mocap=0.0))
    imp = Take.load(res.take_dir)
    knee = sk.JOINT_INDEX["l_knee"]
    assert np.abs(imp.joints[s_still : s_still + L, knee] - take20.joints[s_still : s_still + L, knee]).max() < 1e-4
    bad = np.isnan(imp.joints).any((1, 2))
    assert bad[s_fast : s_fast + L].all() and bad.sum() == L + 1  # widened by one frame, nothing else
    _, _, _, valid, rep = cache.fill_gaps(imp.joints, imp.violin, imp.bow, 12)
    assert (~valid).sum() == L + 1 and rep["masked_frames"] == L + 1 and rep["filled_frames"] == 0
    fm = res.report["fills_masked"]
    assert fm["runs"] == 1 and fm["markers"] == {"RWRA": 1} and fm["take_frames"] == L + 1
    assert fm["worst_estimate_mm"] > 10 and "fills left out, estimated worse than 10 mm: 1 runs" in res.text
    gaps = res.report["marker_gaps"]
    assert gaps["LKNE"]["filled_runs"] == 1 and gaps["RWRA"]["filled_runs"] == 0
    # With the bound raised past the estimate, the fill is made, as before (and is as far off as the cubic is).
    loose = import_recording(rec / f"{take20.name}.c3d", tmp_path / "out", ImportOptions(
        name="loose", offset_mocap=0.0, max_fill_error_mm=1e4))  # fmt: skip
    assert loose.report["fills_masked"]["runs"] == 0 and not np.isnan(Take.load(loose.take_dir).joints).any()


def test_fill_error_estimates_bound_the_fills_they_keep():
    """The estimate against the truth on the synthetic violinist's markers, 12-frame gaps every 21 frames on
    four markers (the bowing arm, the left hand, the knee), 1 mm noise: every fill kept at the 10 mm bound is
    within 10 mm of the truth, and the still markers' fills are kept."""
    from violin_lightning.data.importers import processing as pr

    take = synthesize_take(generate_melody(21, 10.0, name="m21"), 3, 21, fps=60)
    labels, P = sm.marker_positions(take)
    Pn = P + np.random.default_rng(0).normal(scale=1e-3 / np.sqrt(3), size=P.shape)
    F, L = P.shape[0], 12
    kept = {}
    for lab in ("RWRA", "RIN4", "LHB", "LKNE"):
        k = labels.index(lab)
        for s in range(30, F - 50, 21):
            ok = np.ones(F, bool)
            ok[s : s + L] = False
            Q = Pn[:, k : k + 1].copy()
            Q[s : s + L] = np.nan
            true = np.linalg.norm(pr.fill_gaps(Q, L)[0][s : s + L, 0] - P[s : s + L, k], axis=-1).max()
            est = pr.fill_error(Pn[:, k], ok, s, s + L, 60)
            if est <= 0.01:
                kept.setdefault(lab, []).append(true)
    assert max(max(v) for v in kept.values()) < 0.01
    assert len(kept["LKNE"]) == len(range(30, F - 50, 21))  # a still knee: every fill kept
