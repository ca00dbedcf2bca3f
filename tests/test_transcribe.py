"""violin-transcribe: the notes T (or the tracker) hears, tidied as the guide tidies them, written as MIDI;
the same notes as violin-generate's transcription.mid; T's windows read in batches with a progress bar
give the rolls of one batch; the console script end to end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pretty_midi
import pytest
import soundfile as sf
import torch

from tests.tiny_models import FEATURES, FPS, N_MELS, WINDOW, fixed_transcriber, save_t, write_audio
from violin_lightning import checkpoints
from violin_lightning.commands.transcribe import transcribe
from violin_lightning.data.features import notes_array
from violin_lightning.models.motion import longform

BIN = Path(sys.executable).parent


def listening_transcriber(std: float = 2.0, bias: float = -3.0):
    """A small T with random weights: its notes follow its input (so a different mel gives different notes)."""
    t = fixed_transcriber(None)
    with torch.no_grad():
        t.head.weight.normal_(0, std, generator=torch.Generator().manual_seed(0))
        t.head.bias.view(3, -1)[:2].fill_(bias)
    return t


def _midi_notes(path: Path) -> np.ndarray:
    return notes_array(pretty_midi.PrettyMIDI(str(path)))


def test_t_writes_the_note_it_hears_over_the_whole_audio(t_ckpt, tmp_path):
    audio = write_audio(tmp_path / "a.wav", 1.5)
    r = transcribe(audio, tmp_path / "a.mid", "t", t_ckpt, progress=False)
    t = checkpoints.load_t(t_ckpt)
    assert t.data_hparams["window"] == WINDOW and checkpoints.t_data_spec(t).features == FEATURES
    n_frames = int(1.5 * FPS) + 1  # the mel's frames (centred STFT)
    assert r["notes"][:, 2].tolist() == [69.0] and r["notes"][0, 0] == 0.0
    assert r["notes"][0, 1] == pytest.approx(n_frames / FPS, abs=1.01 / FPS)
    np.testing.assert_allclose(_midi_notes(tmp_path / "a.mid")[:, :3], r["notes"][:, :3], atol=2e-3)  # MIDI ticks


def test_the_tracker_writes_its_notes_tidied_as_the_guide_plays_them(tmp_path):
    from violin_lightning.data.guide import guide_from_notes
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take
    from violin_lightning.metrics.notes import note_f1
    from violin_lightning.models.transcriber import track_notes

    take = synthesize_take(generate_melody(5, 8.0), 1, 5, fps=30)
    sf.write(tmp_path / "take.wav", take.audio, take.sample_rate)
    r = transcribe(tmp_path / "take.wav", tmp_path / "take.mid", "tracker", fps=30.0, progress=False)
    n_frames = int(len(take.audio) / take.sample_rate * 30) + 1
    expect = guide_from_notes(track_notes(take.audio, take.sample_rate, 30), n_frames, 30.0, tidy=True).notes
    np.testing.assert_allclose(r["notes"], expect)
    assert note_f1(notes_array(take.midi), _midi_notes(tmp_path / "take.mid")) > 0.5


def test_the_file_is_the_transcription_violin_generate_writes(t_ckpt, m_ckpt, tmp_path, monkeypatch):
    from violin_lightning.commands import generate

    monkeypatch.setattr("shutil.which", lambda name: None)
    listening = save_t(listening_transcriber(), tmp_path / "listening.ckpt")
    audio = write_audio(tmp_path / "a.wav", 2.0)
    generate.generate(audio, m_ckpt, tmp_path / "gen", steps=2, video=False, progress=False, guide="t",
                      t_ckpt=listening)
    r = transcribe(audio, tmp_path / "t.mid", "t", listening, progress=False)
    written = _midi_notes(tmp_path / "t.mid")
    assert len(written) >= 2 and r["repairs"]  # a T that hears many notes: the validator had work to do
    np.testing.assert_array_equal(written, _midi_notes(tmp_path / "gen" / "transcription.mid"))


def test_long_audio_is_read_in_batches_with_a_progress_bar_and_the_same_rolls(capsys):
    t = listening_transcriber(0.3, -3.0)  # rolls that follow the input, so that batching errors would show
    mel = np.random.default_rng(0).normal(-6, 1, (300, N_MELS)).astype(np.float32)
    one = longform.transcribe_long(t, mel, WINDOW, batch_windows=64)
    capsys.readouterr()
    batched = longform.transcribe_long(t, mel, WINDOW, progress=True, batch_windows=4)
    err = capsys.readouterr().err
    assert "T: 100%" in err and "24/24" in err  # 24 windows in 6 batches
    np.testing.assert_allclose(batched, one, atol=1e-6)
    longform.transcribe_long(t, mel, WINDOW, progress=True, batch_windows=64)
    assert "T:" not in capsys.readouterr().err  # one batch: no bar


def test_a_t_checkpoint_without_data_settings_uses_the_defaults_and_says_so(tmp_path):
    path = save_t(fixed_transcriber(69), tmp_path / "old.ckpt", data=False)
    with pytest.warns(UserWarning, match="no data settings in the checkpoint; using the data defaults"):
        spec = checkpoints.t_data_spec(checkpoints.load_t(path))
    assert spec.window == 480 and spec.fps == FPS and spec.n_mels == N_MELS


def test_the_console_script_end_to_end(t_ckpt, tmp_path):
    audio = write_audio(tmp_path / "in put.wav", 1.0)
    out = tmp_path / "notes.mid"
    run = subprocess.run([str(BIN / "violin-transcribe"), f"audio='{audio}'", f"t_ckpt={t_ckpt}", f"out={out}",
                          f"paths.root_dir={tmp_path}"], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)  # fmt: skip
    assert run.returncode == 0, run.stderr[-1500:]
    assert [n.pitch for n in pretty_midi.PrettyMIDI(str(out)).instruments[0].notes] == [69]
    assert "violin-transcribe: wrote" in run.stderr and "1 notes" in run.stderr
    again = subprocess.run([str(BIN / "violin-transcribe"), f"audio='{audio}'", f"t_ckpt={t_ckpt}", f"out={out}"],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)  # fmt: skip
    want = f"violin-transcribe: error: out: {out} exists; choose another out=... or overwrite=true"
    assert again.returncode == 2 and again.stderr.strip() == want
    helped = subprocess.run([str(BIN / "violin-transcribe"), "--help"], capture_output=True, text=True, timeout=300,
                            cwd=tmp_path)
    assert helped.returncode == 0 and "source: t" in helped.stdout


def test_a_heard_pitch_above_the_fingerings_reach_is_moved_an_octave_not_a_crash():
    """T's rolls reach MIDI 102, the fingering E5 + 24 stops = 100: the guide's validator moves 101 and
    102 down an octave (as it moves any note outside the range) instead of failing in the planner."""
    from violin_lightning.data.guide import guide_from_notes

    g = guide_from_notes(np.array([[0.1, 0.6, 101, 80], [0.6, 0.9, 102, 80], [0.9, 1.2, 100, 80]]), 45, FPS, tidy=True)
    assert g.notes[:, 2].tolist() == [89.0, 90.0,
                                      100.0] and g.repairs == {"transposed by octaves into the violin's range": 2}
