"""make eval-transcription: the soundfonts found once by real path, the one-line notices and clean skips
without FluidSynth or basic-pitch, the scoring against F1s computed by hand, and the table end to end on
the smoke takes (its numbers against the measures computed independently)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import compose_config
from violin_lightning.commands import eval_transcription as et

HAVE_FLUIDSYNTH = bool(shutil.which("fluidsynth")) and bool(et.find_soundfonts())


def test_soundfonts_are_counted_once_by_real_path(tmp_path):
    """Debian's layout: real files, a default-GM link through an alternatives folder to one of them, a
    second name for a file in another folder, and a link to nothing."""
    sf2, sf3, alt = tmp_path / "sf2", tmp_path / "sf3", tmp_path / "alternatives"
    for d in (sf2, sf3, alt):
        d.mkdir()
    (sf2 / "FluidR3_GM.sf2").write_bytes(b"RIFF")
    (sf2 / "TimGM6mb.sf2").write_bytes(b"RIFF")
    (sf3 / "MuseScore_General_Lite.sf3").write_bytes(b"RIFF")
    os.symlink(sf2 / "FluidR3_GM.sf2", alt / "default-GM.sf2")
    os.symlink(alt / "default-GM.sf2", sf2 / "default-GM.sf2")  # a link to a link
    os.symlink(sf3 / "MuseScore_General_Lite.sf3", alt / "default-GM.sf3")
    os.symlink(alt / "default-GM.sf3", sf3 / "default-GM.sf3")
    os.symlink(sf3 / "MuseScore_General_Lite.sf3", sf3 / "MuseScore_General.sf3")
    os.symlink(tmp_path / "gone.sf2", sf2 / "broken.sf2")
    found = et.find_soundfonts([str(sf2 / "*.sf2"), str(sf3 / "*.sf3")])
    assert found == [str((sf2 / "FluidR3_GM.sf2").resolve()), str((sf3 / "MuseScore_General_Lite.sf3").resolve()),
                     str((sf2 / "TimGM6mb.sf2").resolve())]  # fmt: skip


def test_without_fluidsynth_or_a_soundfont_one_line_says_so(monkeypatch):
    monkeypatch.setattr(et.shutil, "which", lambda name: None)
    found, why = et.fluidsynth_soundfonts()
    assert found == [] and why.startswith("no fluidsynth command") and "\n" not in why
    monkeypatch.setattr(et.shutil, "which", lambda name: "/usr/bin/fluidsynth")
    monkeypatch.setattr(et, "find_soundfonts", lambda patterns=None: [])
    found, why = et.fluidsynth_soundfonts()
    assert found == [] and why.startswith("no FluidSynth soundfont found") and "\n" not in why


def test_the_scores_are_the_f1s_computed_by_hand():
    """Four true notes; five read: two right (onset within 50 ms, same pitch), one at a right onset but a
    semitone off, one 80 ms late, one extra. Note F1: 2 matches, P = 2/5, R = 2/4, F1 = 2PR/(P+R) = 4/9.
    Onset F1 (pitch-agnostic, unique onsets): the read onsets 0.00, 0.53, 1.00, 1.58, 2.50 against 0.0,
    0.5, 1.0, 1.5: three within 50 ms, P = 3/5, R = 3/4, F1 = 2/3."""
    ref = np.array([[0.0, 0.4, 69, 80], [0.5, 0.9, 71, 80], [1.0, 1.4, 72, 80], [1.5, 1.9, 74, 80]])
    est = np.array([[0.0, 0.3, 69, 80], [0.53, 0.9, 71, 80], [1.0, 1.2, 73, 80], [1.58, 1.9, 74, 80],
                    [2.5, 2.8, 60, 80]])
    got = et.score_notes(ref, est)
    assert got["note_f1"] == pytest.approx(4 / 9) and got["onset_f1"] == pytest.approx(2 / 3)
    offsets_ignored = est.copy()
    offsets_ignored[:, 1] += 5.0  # no offset criterion
    assert et.score_notes(ref, offsets_ignored)["note_f1"] == pytest.approx(4 / 9)


def _cfg(tmp_path, smoke_dataset, t_ckpt, *extra):
    return compose_config("eval_transcription", tmp_path, [f"paths.data_dir={smoke_dataset}", f"t_ckpt={t_ckpt}",
                                                           f"out={tmp_path}/table", "progress=false",
                                                           *extra])  # fmt: skip


def test_the_table_skips_fluidsynth_and_basic_pitch_cleanly_and_scores_each_take(smoke_dataset, t_ckpt, m_ckpt,
        tmp_path,
                                                                                 monkeypatch, capsys):  # fmt: skip
    from violin_lightning.data.features import notes_array
    from violin_lightning.data.guide import guide_from_notes
    from violin_lightning.data.take import Take
    from violin_lightning.metrics.notes import note_f1, onset_f1
    from violin_lightning.models.transcriber import track_notes

    monkeypatch.setattr(et, "find_soundfonts", lambda patterns=None: [])
    monkeypatch.setattr(et, "basic_pitch_available", lambda: False)
    cfg = _cfg(tmp_path, smoke_dataset, t_ckpt, f"ckpt={m_ckpt}", "takes=1", "steps=2")
    r = et.evaluate_transcription(cfg)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("eval-transcription: ")]
    # no soundfont, or (on a machine without it) no fluidsynth command at all: one line either way
    skipped = ("eval-transcription: no FluidSynth soundfont found", "eval-transcription: no fluidsynth command")
    assert sum(ln.startswith(skipped) for ln in lines) == 1, lines
    assert any(ln.startswith("eval-transcription: basic-pitch is not importable") for ln in lines)
    assert r["conditions"] == ["NumPy synthesiser (training timbre)", "randomiser, held-out seeds"]
    assert r["sources"] == ["t", "tracker"]
    md = Path(r["notes_md"]).read_text()
    assert "basic-pitch" not in md.split("Protocol:")[0] and "| T | T tidied | tracker | tracker tidied |" in md
    # the numbers, against the measures computed here: the fixed T hears one 69 over the whole take
    name = r["per_take"][0]["take"]
    take = Take.load(Path(smoke_dataset) / name)
    ref = notes_array(take.midi)
    row = r["per_take"][0]
    n_frames = int(len(take.audio) / take.sample_rate * 30) + 1
    assert row["T"] == pytest.approx(note_f1(ref, np.array([[0.0, n_frames / 30, 69, 100]])))
    tracked = track_notes(take.audio, take.sample_rate, 30.0)
    tracked = tracked[tracked[:, 0] < n_frames / 30]
    assert row["tracker"] == pytest.approx(note_f1(ref,
                                                   tracked)) and row["tracker onset"] == pytest.approx(onset_f1(ref,
                                                           tracked))
    tidy = guide_from_notes(tracked, n_frames, 30.0, tidy=True).notes
    assert row["tracker tidied"] == pytest.approx(note_f1(ref, tidy))
    for k in ("motion note F1", "string acc", "L1", "Jerk ×GT"):
        assert np.isfinite(row[k]), k
    assert r["rows"][0]["L1 ×training"] == pytest.approx(1.0)
    # the tracker's notes were kept by the audio's hash: a second run reads them back
    cached = sorted((tmp_path / "cache" / "eval_transcription").glob("tracker-*.npy"))
    assert len(cached) == 2  # two conditions of one take
    np.testing.assert_array_equal(np.load(cached[0]).shape[1:], (4,))


@pytest.mark.skipif(not HAVE_FLUIDSYNTH, reason="needs the fluidsynth command and a soundfont")
def test_the_fluidsynth_rows_on_every_soundfont_and_the_room_on_the_base_one(smoke_dataset, t_ckpt, tmp_path):
    cfg = _cfg(tmp_path, smoke_dataset, t_ckpt, "motion=false", "takes=1", "sources=[t]", "rooms=[1.5]",
               "room_distances=[distant]",
               "noise_snr_db=[]", "accompaniment_snr_db=[]", "held_out_draws=0")  # fmt: skip
    r = et.evaluate_transcription(cfg)
    fonts = et.find_soundfonts()
    base = next((Path(f).stem for f in fonts if Path(f).stem == "FluidR3_GM"), Path(fonts[0]).stem)
    assert r["conditions"] == ["NumPy synthesiser (training timbre)", *(f"FluidSynth {Path(f).stem}" for f in fonts),
                               f"{base} + room RT60 1.5 s, distant mic"]  # fmt: skip
    assert all(0.0 <= row["T"] <= 1.0 for row in r["per_take"])


@pytest.mark.skipif(not HAVE_FLUIDSYNTH, reason="needs the fluidsynth command and a soundfont")
def test_the_degraded_renderings_keep_the_violin_and_change_the_sound(smoke_dataset):
    from violin_lightning.data.score import Score
    from violin_lightning.data.take import Take

    take = Take.load(sorted(Path(smoke_dataset).glob("*/meta.json"))[0].parent)
    render = et.Renderer(take, Score.from_pretty_midi(take.midi, name=take.piece), 0)
    base = et.find_soundfonts()[0]
    fs = render.audio(et.Condition("fs", "fluidsynth", base))
    rms = float(np.sqrt(np.mean(fs.astype(np.float64) ** 2)))
    assert len(fs) == len(take.audio) and rms > 1e-3
    for c in (et.Condition("room", "room", base, 1.5, {"distance": "distant"}),
              et.Condition("noise", "noise", base, 10.0, {"kind": "pink"}),
              et.Condition("acc", "accompaniment", base, 0.0, {"timbre": "piano"})):  # fmt: skip
        y = render.audio(c)
        diff = float(np.sqrt(np.mean((y.astype(np.float64) - fs) ** 2)))
        assert len(y) == len(fs) and diff > 0.1 * rms, c.name
    noisy = render.audio(et.Condition("noise", "noise", base, 10.0, {"kind": "pink"})).astype(np.float64)
    assert 10 * np.log10(np.mean(fs.astype(np.float64) ** 2) / np.mean((noisy - fs) ** 2)) == pytest.approx(10.0,
            abs=0.1)


@pytest.mark.skipif(not et.basic_pitch_available(), reason="needs basic-pitch and onnxruntime")
def test_basic_pitch_reads_the_synthesised_violin():
    from violin_lightning.data.features import notes_array
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take
    from violin_lightning.metrics.notes import note_f1

    take = synthesize_take(generate_melody(5, 8.0), 1, 5, fps=30)
    notes = et.basic_pitch_notes(take.audio, take.sample_rate)
    assert notes.shape[1] == 4 and (notes[:, 3] >= 1).all() and (notes[:, 3] <= 127).all()
    assert note_f1(notes_array(take.midi), notes) > 0.3
