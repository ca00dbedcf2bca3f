"""T, the transcriber: trained by the real entry point on the smoke experiment, its checkpoint read back
by the one loader with identical outputs, its notes read with the orphan rule; and the training-free
pitch tracker on synthesised audio."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.conftest import compose_config
from violin_lightning import checkpoints
from violin_lightning.metrics.notes import note_f1, rolls_to_notes


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from violin_lightning.commands.train import train

    root = tmp_path_factory.mktemp("t")
    cfg = compose_config("train_t", root, [f"paths.output_dir={root}/run_t", "trainer.max_steps=6"])
    return {"metrics": train(cfg), "root": root, "cfg": cfg}


def test_train_t_links_latest_and_logs_the_note_measures(trained):
    link = trained["root"] / "runs" / "t" / "latest.ckpt"
    assert link.is_symlink() and link.resolve().is_file()
    for k in ("test/note_f1", "test/onset_f1", "test/frame_f1", "val/note_f1"):
        assert 0.0 <= trained["metrics"][k] <= 1.0, k
    assert trained["metrics"]["optimized"] == pytest.approx(trained["metrics"]["val/note_f1"])


def test_the_loader_gives_back_the_same_transcriber(trained):
    path = trained["root"] / "runs" / "t" / "latest.ckpt"
    state = torch.load(path, weights_only=True)  # nothing but tensors and plain containers
    assert checkpoints.checkpoint_kind(state) == "T"
    t = checkpoints.load_t(path)
    again = checkpoints.load_t(path)
    mel = torch.randn(2, 32, 128) - 6
    assert torch.equal(t.transcribe(mel), again.transcribe(mel))
    assert (t.hparams.attention, t.hparams.dropout_kind) == ("banded", "bytes")  # the smoke config's
    assert t.transformer.encoder[0].attn.banded == t.hparams.attn_window
    assert bool(t.mel_normalizer.initialized) and not t.training and not any(p.requires_grad for p in t.parameters())
    with pytest.raises(checkpoints.CheckpointError, match="is a T .* not an M"):
        checkpoints.load_m(path)


def test_orphan_frames_start_a_note_whose_attack_was_missed():
    rolls = np.zeros((30, 3, 48))
    rolls[2, 0, 14] = 1.0  # a note with its onset
    rolls[2:8, 1, 14] = 1.0
    rolls[12:20, 1, 16] = 1.0  # heard, but no onset
    assert [int(p) for p in rolls_to_notes(rolls, 30, 55)[:, 2]] == [69]
    notes = rolls_to_notes(rolls, 30, 55, orphan_frames=3)
    assert notes[:, 2].tolist() == [69, 71] and notes[1, 0] == pytest.approx(12 / 30)
    short = rolls.copy()
    short[12:20, 1, 16] = 0
    short[12:14, 1, 16] = 1.0  # two frames: too short to be a note
    assert len(rolls_to_notes(short, 30, 55, orphan_frames=3)) == 1


def test_the_pitch_tracker_reads_synthesised_violin():
    from violin_lightning.data.features import notes_array
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take
    from violin_lightning.models.transcriber import track_notes

    take = synthesize_take(generate_melody(5, 8.0), 1, 5, fps=30)
    ref = notes_array(take.midi)
    est = track_notes(take.audio, take.sample_rate, 30)
    assert note_f1(ref, est) > 0.5 and set(est[:, 2].astype(int)) <= set(range(54, 104))
    silent = track_notes(np.zeros(take.sample_rate), take.sample_rate, 30)
    assert silent.shape == (0, 4)
