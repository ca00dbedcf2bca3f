"""How well can pitch be read from one frame? A per-frame MLP probe on the fingertip-to-string
coordinates (and the bow pose), trained on the training windows and scored on the test windows.

    python scripts/pitch_probe.py [--context K] [--candidates] [--batches 40] [--steps 1500] [hydra overrides]

With no temporal context (``--context 0``) there are no melodies to memorise, so the gap between the
training and the test accuracy measures how well the per-frame mapping from where the fingers stop
the strings to the pitch generalises to unseen pieces. Accuracy: argmax of the probe's frame logits
against the sounding pitch, over the frames where exactly one note sounds. ``--candidates`` adds
A's pitch-candidate head (``model.pitch_candidates``): the MLP's logits plus gated kernels at each
fingertip's stop on each string and the open strings, so that the probe picks a fingertip and a
string instead of a pitch bin. Default data: ``experiment=demo``.
"""

from __future__ import annotations

import argparse

import hydra
import torch
from hydra import compose, initialize_config_dir

from violin_lightning import skeleton as sk
from violin_lightning.models.components.string_features import (
    N_CANDIDATES,
    PitchCandidates,
    StringCoordinates,
)
from violin_lightning.train import CONFIG_PATH


def gather(loader, n_batches: int, context: int, coords: StringCoordinates) -> tuple[torch.Tensor, ...]:
    """Per valid frame: the features of frames t-K..t+K (edges repeated), the stop semitones
    ``[4, 4]`` of the frame itself and its frame roll ``[P]``."""
    xs, ns, ys = [], [], []
    for _, b in zip(range(n_batches), loader):
        sc = coords.from_motion(b["motion"])
        f = torch.cat([sc.flatten(2), b["motion"][:, :, list(sk.BOW_POSE_ROWS)].flatten(2)], -1)
        n = f.shape[1]
        pad = torch.nn.functional.pad(f.transpose(1, 2), (context, context), mode="replicate").transpose(1, 2)
        stacked = torch.cat([pad[:, k : k + n] for k in range(2 * context + 1)], -1)
        xs.append(stacked[b["mask"]])
        ns.append(sc[..., 0][b["mask"]])
        ys.append(b["midi"][b["mask"]][:, 1])
    return torch.cat(xs), torch.cat(ns), torch.cat(ys)


class Probe(torch.nn.Module):
    """Two hidden layers of 256; with ``candidates`` (a :class:`PitchCandidates`) its logits get the
    gated candidate kernels added, as in A's head."""

    def __init__(self, d_in: int, n_pitches: int, candidates: PitchCandidates | None) -> None:
        super().__init__()
        self.body = torch.nn.Sequential(
            torch.nn.Linear(d_in, 256), torch.nn.GELU(), torch.nn.Linear(256, 256), torch.nn.GELU()
        )
        self.head = torch.nn.Linear(256, n_pitches)
        self.candidates = candidates
        self.gate = torch.nn.Linear(256, N_CANDIDATES) if candidates is not None else None

    def forward(self, x: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        h = self.body(x)
        out = self.head(h)
        if self.candidates is not None:
            out = out + torch.einsum("bc,bcp->bp", self.gate(h), self.candidates(n))
        return out


def accuracy(net: torch.nn.Module, x: torch.Tensor, n: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        p = net(x, n)
    single = y.sum(1) == 1
    return float((p[single].argmax(1) == y[single].argmax(1)).float().mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--context", type=int, default=0, help="frames of context on each side (default 0)")
    p.add_argument("--candidates", action="store_true", help="add the pitch-candidate head (as model.pitch_candidates)")
    p.add_argument("--batches", type=int, default=40, help="training batches to draw frames from (default 40)")
    p.add_argument("--steps", type=int, default=1500, help="probe optimizer steps (default 1500)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", default=["experiment=demo"])
    a = p.parse_args(argv)
    torch.manual_seed(a.seed)
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        cfg = compose("train_a", overrides=[*a.overrides, "paths.output_dir=."])
    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("fit")
    dm.setup("test")
    coords = StringCoordinates()
    x_tr, n_tr, y_tr = gather(dm.train_dataloader(), a.batches, a.context, coords)
    x_te, n_te, y_te = gather(dm.test_dataloader(), 10**9, a.context, coords)
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-3
    x_tr, x_te = (x_tr - mu) / sd, (x_te - mu) / sd
    cands = PitchCandidates(int(cfg.data.pitch_min), int(cfg.data.pitch_max)) if a.candidates else None
    net = Probe(x_tr.shape[1], y_tr.shape[1], cands)
    opt = torch.optim.AdamW(net.parameters(), 2e-3)
    for _ in range(a.steps):
        idx = torch.randint(0, len(x_tr), (512,))
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x_tr[idx], n_tr[idx]), y_tr[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    head = "with the pitch candidates" if a.candidates else "plain head"
    print(f"{len(x_tr)} training frames, {len(x_te)} test frames, context ±{a.context}, {head}")
    print(
        f"frame-pitch accuracy: train {accuracy(net, x_tr, n_tr, y_tr):.3f}, "
        f"test {accuracy(net, x_te, n_te, y_te):.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
