"""Tiny models and inputs that several test modules share: a toy data module, a T that hears one fixed note, a
T checkpoint writer and a test tone. The fixtures built on them (``m_ckpt``, ``a_ckpt``, ``t_ckpt``) are in
``conftest.py``."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
import soundfile as sf
import torch
from torch.utils.data import DataLoader

from violin_lightning import skeleton as sk
from violin_lightning.models.transcriber import TranscriberModule

FPS, WINDOW, N_MELS, N_PREV = 30.0, 24, 16, 4
FEATURES = {"sample_rate": 24000, "n_fft": 512, "fmin": 50.0, "fmax": None}


class ToyData(L.LightningDataModule):
    def __init__(self) -> None:
        super().__init__()
        # The data settings every checkpoint carries (``datamodule_hyper_parameters``).
        self.save_hyperparameters({"fps": FPS, "window": WINDOW, "n_mels": N_MELS} | FEATURES)
        rng = np.random.default_rng(0)
        rest = rng.normal(0, 0.2, (sk.N_ROWS, 3))
        items = []
        for i in range(4):
            tt = np.arange(-N_PREV, WINDOW)[:, None, None] / FPS
            x = rest + 0.03 * np.sin(2 * np.pi * (1 + i) * tt + rng.uniform(0, 6, (1, sk.N_ROWS, 3)))
            items.append({
                "motion": torch.tensor(x[N_PREV:], dtype=torch.float32),
                "prev": torch.tensor(x[:N_PREV], dtype=torch.float32),
                "prev_mask": torch.ones(N_PREV, dtype=torch.bool),
                "mel": torch.tensor(rng.normal(-6, 2, (WINDOW, N_MELS)), dtype=torch.float32),
                "midi": torch.zeros(WINDOW, 3, 48),
                "performer": torch.tensor(i % 2),
                "mask": torch.ones(WINDOW, dtype=torch.bool),
                "take": torch.tensor(i),
            })  # fmt: skip
        self.items = items
        m = torch.cat([it["motion"] for it in items]).numpy()
        mel = torch.cat([it["mel"] for it in items]).numpy()
        self.stats = {"motion_mean": m.mean(0), "motion_std": m.std(0) + 1e-3, "mel_mean": mel.mean(0),
                      "mel_std": mel.std(0)}  # fmt: skip
        self.fps, self.pitch_min, self.pitch_max, self.n_prev, self.n_mels, self.n_performers = (FPS, 55, 102, 4,
                N_MELS, 2)

    def train_dataloader(self):
        return DataLoader(self.items, batch_size=2,
                          collate_fn=lambda b: {k: torch.stack([x[k] for x in b]) for k in b[0]})


def write_audio(path: Path, seconds: float, sr: int = 44100, stereo: bool = True, amp: float = 0.2) -> Path:
    t = np.arange(int(round(seconds * sr))) / sr
    y = amp * np.sin(2 * np.pi * 440 * t) * (0.6 + 0.4 * np.sin(2 * np.pi * 1.3 * t))
    sf.write(str(path), np.stack([y, 0.5 * y], 1) if stereo else y, sr)
    return path


def fixed_transcriber(pitch: int | None = 69) -> TranscriberModule:
    """A T that hears one note of ``pitch`` from its window's start whatever the audio (None: silence)."""
    t = TranscriberModule(d_model=16, n_heads=2, d_ff=32, n_enc=1, n_dec=1, dropout=0.0, n_mels=N_MELS, fps=FPS)
    t.mel_normalizer.set_stats(np.zeros(N_MELS, np.float32), np.ones(N_MELS, np.float32))
    with torch.no_grad():
        t.head.weight.zero_()
        b = t.head.bias.view(3, -1)
        b.fill_(-10.0)
        if pitch is not None:
            b[:2, pitch - 55] = 10.0
    return t.eval()


def save_t(t, path: Path, data: bool = True) -> Path:
    """``t`` saved as a T checkpoint the way the Trainer saves one (with the data module's settings)."""
    state = {"state_dict": t.state_dict(), "hyper_parameters": dict(t.hparams), "transcriber": {"fps": FPS}}
    if data:
        state["datamodule_hyper_parameters"] = {"fps": int(FPS), "n_mels": N_MELS, "window": WINDOW, **FEATURES}
    torch.save(state, path)
    return path
