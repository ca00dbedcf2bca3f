"""Checkpoints saved before a hyperparameter was renamed or an option retired still load
(violin_lightning.checkpoints.RENAMED_HPARAMS, RETIRED_HPARAMS)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from violin_lightning import skeleton
from violin_lightning.checkpoint_io import FOLDED_HPARAMS
from violin_lightning.checkpoints import RENAMED_HPARAMS, load_a, load_m, upgrade_hparams
from violin_lightning.errors import CheckpointError
from violin_lightning.models.audio_generator import CHECKPOINT_KEY, AudioGeneratorModule
from violin_lightning.models.motion.module import MotionDiffusionModule

FPS = 30.0
N_MELS = 16


def _stats() -> dict:
    rng = np.random.default_rng(0)
    return {
        "motion_mean": rng.standard_normal((skeleton.N_ROWS, 3)).astype(np.float32),
        "motion_std": (0.5 + rng.random((skeleton.N_ROWS, 3))).astype(np.float32),
        "mel_mean": rng.standard_normal(N_MELS).astype(np.float32),
        "mel_std": (0.5 + rng.random(N_MELS)).astype(np.float32),
    }


def _old_names(hp: dict, kind: str) -> dict:
    """``hp`` as an earlier version stored it: the current names turned back into the old ones, in place, M's loss
    weights one option per lever again, and the retired options at the value this version always has (A's ``input_mlp``
    came after
    ``candidate_sigma``, M's ``fusion_heads`` after ``max_len``)."""
    back = {new: old for old, new in RENAMED_HPARAMS[kind].items()}
    unfold = {term: flat for flat, term in FOLDED_HPARAMS.get(kind, {}).get("loss_weights", {}).items()}
    out = {}
    for k, v in hp.items():
        if k == "loss_weights" and unfold:  # one option per lever, as M held them
            for term, w in v.items():
                out[back.get(unfold[term], unfold[term])] = w
            continue
        out[back.get(k, k)] = v
        if kind == "A" and k == "candidate_sigma":
            out["input_mlp"] = True
        if kind == "M" and k == "max_len":
            out["fusion_heads"] = hp["n_heads"]
    return out


def _small_m(**kw) -> MotionDiffusionModule:
    torch.manual_seed(0)
    m = MotionDiffusionModule(
        d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, n_performers=2, n_mels=N_MELS, fps=FPS,
        timesteps=20, compute_ard=False, oracle_measures=False, **kw,
    )  # fmt: skip
    m.set_stats(_stats())
    return m


def _small_a(**kw) -> AudioGeneratorModule:
    torch.manual_seed(0)
    a = AudioGeneratorModule(
        d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, fps=FPS, use_velocity_features=False,
        log_media=False, **kw,
    )  # fmt: skip
    st = _stats()
    a.set_input_stats(st["motion_mean"], st["motion_std"])
    return a


def test_upgrade_hparams_renames_in_place_and_copies():
    hp = {"d_model": 8, "velocity_weight": 0.5, "lr": 1e-3, "bone_weight": 0.1}
    up = upgrade_hparams(hp, "M", "m.ckpt")
    assert list(up.items()) == [("d_model", 8), ("loss_weights", {"motion_velocity": 0.5, "bone": 0.1}), ("lr", 1e-3)]
    assert hp == {"d_model": 8, "velocity_weight": 0.5, "lr": 1e-3,
                  "bone_weight": 0.1}  # the checkpoint's own dict is untouched
    up_a = upgrade_hparams({"velocity_weight": 3.0, "velocity_stats_batches": 5}, "A", "a.ckpt")
    assert up_a == {"midi_velocity_weight": 3.0, "feature_stats_batches": 5}
    assert upgrade_hparams({"velocity_weight": 1.0}, "T", "t.ckpt") == {"velocity_weight": 1.0}
    assert upgrade_hparams({"n_heads": 4, "fusion_heads": 4, "lr": 1.0}, "M", "m.ckpt") == {"n_heads": 4, "lr": 1.0}


def test_old_m_checkpoint_loads_with_the_new_name(tmp_path):
    m = _small_m(loss_weights={"motion_velocity": 0.5, "acceleration": 0.25})
    hp = _old_names(dict(m.hparams), "M")
    assert hp["velocity_weight"] == 0.5 and hp["acceleration_weight"] == 0.25 and hp["fusion_heads"] == 2
    assert "loss_weights" not in hp and "motion_velocity_weight" not in hp
    path = tmp_path / "old_m.ckpt"
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": hp}, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "ignoring hyperparameters this version does not have"
        loaded = load_m(path)
    assert loaded.hparams.loss_weights == m.hparams.loss_weights
    assert loaded.hparams.loss_weights["motion_velocity"] == 0.5 and loaded.hparams.loss_weights["acceleration"] == 0.25
    assert "velocity_weight" not in loaded.hparams and "acceleration_weight" not in loaded.hparams
    assert list(loaded.hparams) == list(m.hparams)
    for k, v in m.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    # The loaded weight is used: the smoothness term is in the loss.
    B, F = 2, 12
    g = torch.Generator().manual_seed(3)
    batch = {
        "motion": torch.randn(B, F, skeleton.N_ROWS, 3, generator=g), "mel": torch.randn(B, F, N_MELS, generator=g),
        "performer": torch.tensor([0, 1]), "mask": torch.ones(B, F, dtype=torch.bool),
    }  # fmt: skip
    out = loaded.compute_losses(batch, t=torch.tensor([2, 9]), noise=torch.randn(B, F, skeleton.N_ROWS, 3, generator=g))
    want = out["loss_pose"] + 0.5 * out["loss_motion_velocity"] + 0.25 * out["loss_acceleration"]
    torch.testing.assert_close(out["loss"], want)


def test_old_a_checkpoint_loads_with_the_new_names(tmp_path):
    a = _small_a(midi_velocity_weight=3.0, feature_stats_batches=5)
    desc = a.describe()
    desc["hparams"] = _old_names(desc["hparams"], "A")
    assert {"velocity_weight", "velocity_stats_batches", "input_mlp"} <= set(desc["hparams"])
    path = tmp_path / "old_a.ckpt"
    torch.save({"state_dict": a.state_dict(), CHECKPOINT_KEY: desc}, path)
    loaded = load_a(path)
    assert loaded.hparams.midi_velocity_weight == 3.0
    assert loaded.hparams.feature_stats_batches == 5
    assert not {"velocity_weight", "velocity_stats_batches", "input_mlp"} & set(loaded.hparams)
    assert list(loaded.hparams) == list(a.hparams)
    x = 0.3 + 0.05 * torch.randn(1, 10, skeleton.N_ROWS, 3, generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(loaded.midi_from_motion(x), a.eval().midi_from_motion(x), rtol=0, atol=0)


def test_checkpoint_with_old_and_new_name_is_refused(tmp_path):
    m = _small_m()
    hp = _old_names(dict(m.hparams), "M") | {"motion_velocity_weight": 1.0}
    path = tmp_path / "both.ckpt"
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": hp}, path)
    with pytest.raises(CheckpointError, match=r"both\.ckpt .*velocity_weight and motion_velocity_weight"):
        load_m(path)
    hp = dict(m.hparams) | {"bone_weight": 1.0}  # a lever's old option beside the mapping that replaced it
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": hp}, path)
    with pytest.raises(CheckpointError, match=r"both\.ckpt holds both loss_weights and .*bone_weight"):
        load_m(path)


def test_retired_option_at_another_value_is_refused(tmp_path):
    m = _small_m()
    hp = _old_names(dict(m.hparams), "M") | {"fusion_heads": 1}  # n_heads is 2
    path = tmp_path / "heads.ckpt"
    torch.save({"state_dict": m.state_dict(), "hyper_parameters": hp}, path)
    with pytest.raises(CheckpointError, match=r"heads\.ckpt was trained with fusion_heads=1, .*fusion_heads=2"):
        load_m(path)
    a = _small_a()
    desc = a.describe()
    desc["hparams"] = _old_names(desc["hparams"], "A") | {"input_mlp": False}
    path = tmp_path / "linear_in.ckpt"
    torch.save({"state_dict": a.state_dict(), CHECKPOINT_KEY: desc}, path)
    with pytest.raises(CheckpointError, match=r"linear_in\.ckpt was trained with input_mlp=False"):
        load_a(path)
