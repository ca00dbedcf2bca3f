"""The prepared cache: contents against direct computation, keys, atomicity, gaps and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from tests._pins import RECORD, assert_pinned, mismatches
from tests._takes import make_dataset, make_take, sine_audio
from violin_lightning import geometry
from violin_lightning import skeleton as sk
from violin_lightning.data import cache as C
from violin_lightning.data.features import mel_spectrogram, midi_rolls
from violin_lightning.data.take import Take


def _prep(data, cache, **kw):
    kw.setdefault("progress", False)
    kw.setdefault("report", False)
    return C.prepare(data, cache, **kw)


def _arrays(man, name):
    t = next(t for t in man.takes if t.name == name)
    return C.open_entry(Path(t.entry), man.feature_cfg, name), t


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache")
    make_dataset(root / "data", n_performers=2, n_pieces=4, n_frames=240)
    man = _prep(root / "data", root / "cache")
    return root, man


def test_entry_matches_direct_computation_and_round_trips(prepared):
    root, man = prepared
    assert len(man.takes) == 8
    name = man.takes[0].name
    a, t = _arrays(man, name)
    take = Take.load(root / "data" / name)
    np.testing.assert_allclose(a["motion"], take.model_tensor(), atol=1e-6)
    np.testing.assert_array_equal(a["mel"],
                                  mel_spectrogram(take.audio, take.sample_rate, 60, target_sr=24000, n_frames=240))
    np.testing.assert_array_equal(a["midi"], midi_rolls(take.midi, 240, 60))
    assert a["valid"].all() and a["motion"].shape == (240, 77, 3) and a["midi"].shape == (240, 3, 48)
    # world -> violin-local -> world is exact
    joints, bow = geometry.from_model_tensor(np.asarray(a["motion"], np.float64), np.asarray(a["violin"], np.float64))
    assert np.abs(joints - take.joints).max() < 1e-6
    assert np.abs(bow - take.bow).max() < 1e-6
    assert isinstance(a["motion"], np.memmap)



#: Float32 rounding steps of the cache's deepest array, the mel (resampling, an FFT of 2048, the mel filters'
#: matrix product and a log): the tolerance of its pin (tests/_pins.py).
CACHE_DEPTH = 64


def _pin_arrays(man) -> dict:
    """Every entry's arrays and split, and the statistics, by name: what the cache pin holds."""
    out = {}
    for t in man.takes:
        out |= {f"{t.name}/{k}": np.asarray(v) for k, v in C.open_entry(Path(t.entry), man.feature_cfg, t.name).items()}
        out[f"{t.name}/split"] = t.split
    return out | {f"stats/{k}": v for k, v in man.stats.items()}


def test_prepared_arrays_are_the_recorded_ones(prepared):
    """The cache's arrays and statistics are the ones recorded for this dataset, within float32's rounding
    (their fingerprints, tests/pins/cache.json), and the splits are the recorded ones exactly."""
    root, man = prepared
    assert_pinned("cache", "prepared", _pin_arrays(man), CACHE_DEPTH)
    assert man.splits == {"train": ["piece01", "piece03"], "val": ["piece00"], "test": ["piece02"]}


@pytest.mark.skipif(RECORD, reason="recording pins")
@pytest.mark.parametrize("mutation", ["seed + 1", "fmin x 1.0001", "LOG_FLOOR x 1.0001"])
def test_the_cache_pin_fails_on_a_seed_or_a_constant_changed(tmp_path, monkeypatch, mutation):
    """The pin keeps the protection of a hash: the dataset's seed + 1, or one constant of the cache or its
    features x 1.0001, moves the fingerprints beyond the tolerance."""
    from violin_lightning.data import features

    seed = 1 if mutation == "seed + 1" else 0
    if mutation.startswith("fmin"):  # the mel's lowest frequency, a default of the cache's features
        monkeypatch.setitem(C.DEFAULT_FEATURES, "fmin", C.DEFAULT_FEATURES["fmin"] * 1.0001)
    if mutation.startswith("LOG_FLOOR"):
        monkeypatch.setattr(features, "LOG_FLOOR", features.LOG_FLOOR * 1.0001)
    make_dataset(tmp_path / "data", n_performers=2, n_pieces=4, n_frames=240, seed=seed)
    man = _prep(tmp_path / "data", tmp_path / "cache")
    bad = mismatches("cache", "prepared", _pin_arrays(man), CACHE_DEPTH, record=False)
    assert bad and not any("missing" in b or "not pinned" in b for b in bad), bad


def test_stats_from_training_split_only(prepared):
    root, man = prepared
    train = [t for t in man.takes if t.split == "train"]
    assert train and len(train) < len(man.takes)
    x = np.concatenate([Take.load(root / "data" / t.name).model_tensor() for t in train]).astype(np.float64)
    mel = np.concatenate([np.asarray(_arrays(man, t.name)[0]["mel"], np.float64) for t in train])
    st = man.stats
    np.testing.assert_allclose(st["motion_mean"], x.mean(0), atol=1e-5)
    np.testing.assert_allclose(st["motion_std"], np.maximum(x.std(0), C.STD_FLOOR), rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(st["mel_mean"], mel.mean(0), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(st["mel_std"], np.maximum(mel.std(0), C.STD_FLOOR), rtol=1e-3, atol=1e-4)
    assert all(v.dtype == np.float32 for v in st.values())
    # the whole dataset would give other statistics
    allx = np.concatenate([Take.load(root / "data" / t.name).model_tensor() for t in man.takes])
    assert np.abs(allx.mean(0) - st["motion_mean"]).max() > 1e-3


def test_splits_by_piece_stratified_and_seeded(prepared):
    _, man = prepared
    pieces = [set(man.splits[s]) for s in C.SPLITS]
    assert not (pieces[0] & pieces[1] or pieces[0] & pieces[2] or pieces[1] & pieces[2])
    assert set().union(*pieces) == {t.piece for t in man.takes}
    for t in man.takes:
        assert t.piece in man.splits[t.split]
    takes = [{"piece": f"q{i}", "performer": f"p{i % 3}", "n_frames": 100} for i in range(20)]
    takes += [{"piece": f"q{i}", "performer": f"p{(i + 1) % 3}", "n_frames": 100} for i in range(20)]
    a = C.make_splits(takes, 0.15, 0.15, seed=1)
    assert a == C.make_splits(takes, 0.15, 0.15, seed=1)
    assert a != C.make_splits(takes, 0.15, 0.15, seed=2)
    assert [len(a[s]) for s in C.SPLITS] == [14, 3, 3]
    for s in ("val", "test"):  # every performer has frames in every split
        perf = {t["performer"] for t in takes if t["piece"] in a[s]}
        assert perf == {"p0", "p1", "p2"}


def test_split_file(tmp_path, prepared):
    root, _ = prepared
    f = tmp_path / "split.json"
    f.write_text(json.dumps({"train": ["piece00", "piece01"], "val": ["piece02"], "test": ["piece03"]}))
    man = _prep(root / "data", root / "cache", split={"split_file": str(f)})
    assert man.splits == {"train": ["piece00", "piece01"], "val": ["piece02"], "test": ["piece03"]}
    f.write_text(json.dumps({"train": ["piece00", "piece01"], "val": ["piece02", "piece01"], "test": ["piece03"]}))
    with pytest.raises(C.PrepareError, match="piece01"):
        _prep(root / "data", root / "cache", split={"split_file": str(f)})
    f.write_text(json.dumps({"train": ["piece00"], "val": ["piece02"], "test": ["piece03"]}))
    with pytest.raises(C.PrepareError, match="piece01"):
        _prep(root / "data", root / "cache", split={"split_file": str(f)})


def test_change_rebuilds_and_stale_is_never_read(tmp_path):
    make_dataset(tmp_path / "data", n_performers=1, n_pieces=3, n_frames=120)
    man = _prep(tmp_path / "data", tmp_path / "cache")
    t0 = man.takes[0]
    C.load_manifest(tmp_path / "data", tmp_path / "cache")  # fresh: fine
    # change the audio of one take: its key changes, a new entry is built, the old is not read
    take = Take.load(t0.take_dir)
    take.audio = sine_audio(2.0, 24000, freq=880.0)
    take.save(t0.take_dir, overwrite=True)
    with pytest.raises(C.PrepareError, match=t0.name):
        C.load_manifest(tmp_path / "data", tmp_path / "cache")
    man2 = _prep(tmp_path / "data", tmp_path / "cache")
    t1 = next(t for t in man2.takes if t.name == t0.name)
    assert t1.entry != t0.entry
    np.testing.assert_array_equal(
        C.open_entry(Path(t1.entry), man2.feature_cfg)["mel"],
        mel_spectrogram(Take.load(t0.take_dir).audio, 24000, 60, n_frames=120),
    )
    assert [t.entry for t in man2.takes[1:]] == [t.entry for t in man.takes[1:]]  # others reused
    # a feature-config change gives new entries with the new shape
    man3 = _prep(tmp_path / "data", tmp_path / "cache", feature_cfg={"n_mels": 64})
    assert all(t.entry not in {u.entry for u in man2.takes} for t in man3.takes)
    assert C.open_entry(Path(man3.takes[0].entry), man3.feature_cfg)["mel"].shape == (120, 64)
    assert man3.stats["mel_mean"].shape == (64,)


def test_interrupted_write_is_never_read(tmp_path, monkeypatch):
    make_dataset(tmp_path / "data", n_performers=1, n_pieces=3, n_frames=120)
    real_save = np.save
    calls = {"n": 0}

    def dying_save(path, arr):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt("killed mid-write")
        real_save(path, arr)

    monkeypatch.setattr(C.np, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        _prep(tmp_path / "data", tmp_path / "cache")
    monkeypatch.setattr(C.np, "save", real_save)
    takes_dir = tmp_path / "cache" / "takes"
    assert not list((tmp_path / "cache").glob("manifest-*.json"))
    assert not any((p / C.COMPLETE).exists() for p in takes_dir.iterdir())
    with pytest.raises(C.PrepareError, match="no prepared cache"):
        C.load_manifest(tmp_path / "data", tmp_path / "cache")
    # a hard kill leaves a temporary directory and (worse) a final-named entry without COMPLETE
    key = C.take_key(tmp_path / "data" / "perf0_piece00", C.feature_config())
    half = takes_dir / f"perf0_piece00-{key}"
    half.mkdir()
    np.save(half / "motion.npy", np.full((120, 77, 3), 123.0, np.float32))
    dead = takes_dir / f".tmp-perf0_piece00-{key}-999999999-abc"
    dead.mkdir()
    man = _prep(tmp_path / "data", tmp_path / "cache")
    a = C.open_entry(half, man.feature_cfg)
    assert float(np.abs(a["motion"]).max()) < 10  # rebuilt, not the garbage
    assert not dead.exists()


def test_corrupt_npy_is_rebuilt_or_a_clear_error(tmp_path):
    make_dataset(tmp_path / "data", n_performers=1, n_pieces=3, n_frames=120)
    man = _prep(tmp_path / "data", tmp_path / "cache")
    t = man.takes[1]
    mel = Path(t.entry) / "mel.npy"
    good = np.load(mel).copy()
    data = mel.read_bytes()
    mel.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(C.PrepareError, match=t.name):
        C.open_entry(Path(t.entry), man.feature_cfg, t.name)["mel"].sum()
    _prep(tmp_path / "data", tmp_path / "cache")
    np.testing.assert_array_equal(np.load(mel), good)
    mel.write_bytes(b"garbage" * 10)  # header destroyed
    with pytest.raises(C.PrepareError, match=f"{t.name}.*mel.npy"):
        C.open_entry(Path(t.entry), man.feature_cfg, t.name)
    _prep(tmp_path / "data", tmp_path / "cache")
    np.testing.assert_array_equal(np.load(mel), good)


def test_fill_gaps_against_linear_reference():
    take = make_take(200, seed=4)
    j, v, b = take.joints.copy(), take.violin.copy(), take.bow.copy()
    j[50:55, 10] = np.nan  # short, one joint
    v[100:103] = np.nan  # short, whole violin pose
    j[140:180, 3] = np.nan  # long: masked
    b[0:2] = np.nan  # at the start: masked
    jf, vf, bf, valid, rep = C.fill_gaps(j, v, b, max_gap_frames=10)
    assert rep == {"gaps": 4, "filled_runs": 2, "filled_frames": 8, "masked_runs": 2, "masked_frames": 42}
    assert valid[50:55].all() and valid[100:103].all() and not valid[140:180].any() and not valid[:2].any()
    assert valid.sum() == 200 - 42
    for f in range(50, 55):
        w = (f - 49) / 6
        np.testing.assert_allclose(jf[f, 10], (1 - w) * take.joints[49, 10] + w * take.joints[55, 10], atol=1e-6)
    np.testing.assert_allclose(vf[101, 3], (take.violin[99, 3] * 2 + take.violin[103, 3] * 2) / 4, atol=1e-6)
    R = vf[100:103, :3].astype(np.float64)
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    assert np.isfinite(jf).all() and np.isfinite(bf).all()
    np.testing.assert_array_equal(jf[~np.isnan(j).any(axis=(1, 2))], take.joints[~np.isnan(j).any(axis=(1, 2))])


# --- bad input: each gives a correct result or one clear error naming the take -------------


def _one(tmp_path, take, name="bad_take"):
    take.save(tmp_path / "data" / name)
    return tmp_path / "data" / name


def _two_good(tmp_path):
    for i in range(3):
        make_take(120, performer="p0", piece=f"good{i}", seed=i).save(tmp_path / "data" / f"good{i}")


def test_bad_truncated_wav(tmp_path):
    _two_good(tmp_path)
    d = _one(tmp_path, make_take(120, piece="x"))
    data = (d / "audio.wav").read_bytes()
    (d / "audio.wav").write_bytes(data[: len(data) // 2])
    with pytest.raises(C.PrepareError, match=r"take bad_take .*audio"):
        _prep(tmp_path / "data", tmp_path / "cache")
    man = _prep(tmp_path / "data", tmp_path / "cache", on_error="skip")
    assert [s["name"] for s in man.skipped] == ["bad_take"] and len(man.takes) == 3
    assert "bad_take" in C.format_report(man)


def test_bad_stereo_and_odd_sample_rates_work(tmp_path):
    _two_good(tmp_path)
    t = make_take(120, piece="x", seed=5)
    d = _one(tmp_path, t, "stereo")
    y = sine_audio(2.0, 24000, clicks=(1.0,))
    sf.write(d / "audio.wav", np.stack([y, y], 1), 24000, subtype="PCM_16")
    for sr in (22050, 44100):
        tt = make_take(120, piece=f"x{sr}", seed=6, sr=sr, audio=sine_audio(2.0, sr, clicks=(1.0,)))
        _one(tmp_path, tt, f"sr{sr}")
    man = _prep(tmp_path / "data", tmp_path / "cache")
    ref = mel_spectrogram(y, 24000, 60, n_frames=120)
    for n, tol in (("stereo", 1e-3), ("sr22050", 0.5), ("sr44100", 0.5)):
        mel = np.asarray(_arrays(man, n)[0]["mel"])
        assert int(np.argmax(np.exp(mel).sum(1))) == 60, n
        assert np.median(np.abs(mel - ref)) < tol, n


def test_bad_empty_midi_gives_empty_rolls(tmp_path):
    _two_good(tmp_path)
    _one(tmp_path, make_take(120, piece="x", notes=[]), "empty_midi")
    man = _prep(tmp_path / "data", tmp_path / "cache")
    a, t = _arrays(man, "empty_midi")
    assert a["midi"].shape == (120, 3, 48) and float(np.abs(a["midi"]).sum()) == 0 and t.report["notes"] == 0


def test_bad_nan_runs_short_filled_long_masked(tmp_path):
    _two_good(tmp_path)
    t = make_take(300, piece="x", seed=7)
    t.joints[100:105, 20] = np.nan
    t.joints[200:260] = np.nan
    _one(tmp_path, t, "gappy")
    man = _prep(tmp_path / "data", tmp_path / "cache", feature_cfg={"max_gap_frames": 10})
    a, e = _arrays(man, "gappy")
    assert a["valid"][100:105].all() and not a["valid"][200:260].any() and a["valid"].sum() == 240
    assert np.isfinite(a["motion"]).all()
    assert e.report["filled_frames"] == 5 and e.report["masked_frames"] == 60


def test_bad_mismatched_lengths(tmp_path):
    _two_good(tmp_path)
    _one(tmp_path, make_take(120, piece="x", audio=sine_audio(1.5, 24000)), "short_audio")
    with pytest.raises(C.PrepareError, match=r"take short_audio .*lasts"):
        _prep(tmp_path / "data", tmp_path / "cache")
    # within tolerance (50 ms short): works, mel padded with silence
    shutil.rmtree(tmp_path / "data" / "short_audio")
    _one(tmp_path, make_take(120, piece="x", audio=sine_audio(1.95, 24000)), "slightly_short")
    man = _prep(tmp_path / "data", tmp_path / "cache")
    assert _arrays(man, "slightly_short")[0]["mel"].shape == (120, 128)


def test_bad_corrupt_motion_and_wrong_fps(tmp_path):
    _two_good(tmp_path)
    d = _one(tmp_path, make_take(120, piece="x"), "corrupt_motion")
    (d / "motion.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(C.PrepareError, match=r"take corrupt_motion .*motion"):
        _prep(tmp_path / "data", tmp_path / "cache")
    shutil.rmtree(d)
    _one(tmp_path, make_take(60, fps=30, piece="x"), "fps30")
    with pytest.raises(C.PrepareError, match=r"take fps30 .*30 fps"):
        _prep(tmp_path / "data", tmp_path / "cache")


def test_bad_missing_directory_and_empty_dataset(tmp_path):
    with pytest.raises(C.PrepareError, match="does not exist"):
        _prep(tmp_path / "nowhere", tmp_path / "cache")
    (tmp_path / "empty").mkdir()
    with pytest.raises(C.PrepareError, match="no takes"):
        _prep(tmp_path / "empty", tmp_path / "cache")
    _two_good(tmp_path)
    d = _one(tmp_path, make_take(120, piece="x"), "no_midi")
    (d / "score.mid").unlink()
    with pytest.raises(C.PrepareError, match=r"take no_midi .*score.mid"):
        _prep(tmp_path / "data", tmp_path / "cache")


def test_parallel_equals_serial_and_cli(tmp_path, capsys):
    from violin_lightning.commands.prepare import main

    make_dataset(tmp_path / "data", n_performers=1, n_pieces=3, n_frames=120)
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0 and "--data-dir" in capsys.readouterr().out
    rc = main(["--data-dir", str(tmp_path / "data"), "--cache-dir", str(tmp_path / "c2"), "--workers", "2",
               "--no-progress"])
    assert rc == 0 and "3 takes" in capsys.readouterr().out
    m2 = C.load_manifest(tmp_path / "data", tmp_path / "c2")
    m1 = _prep(tmp_path / "data", tmp_path / "c1")
    for a, b in zip(m1.takes, m2.takes):
        for k in C.ARRAYS:
            np.testing.assert_array_equal(np.load(Path(a.entry) / f"{k}.npy"), np.load(Path(b.entry) / f"{k}.npy"))
    assert main(["--data-dir", str(tmp_path / "missing")]) == 2  # bad input: exit 2, one line
    assert "does not exist" in capsys.readouterr().err


def test_model_tensor_layout(prepared):
    _, man = prepared
    a, _ = _arrays(man, man.takes[0].name)
    R = np.asarray(a["motion"][:, sk.BOW_R_ROWS], np.float64)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
