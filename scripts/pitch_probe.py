"""How well can pitch be read from one frame? A per-frame MLP probe on the fingertip-to-string
coordinates (and the bow pose), trained on the training windows and scored on the test windows.

    python scripts/pitch_probe.py [--context K] [--batches 40] [--steps 1500] [hydra overrides]

With no temporal context (``--context 0``) there are no melodies to memorise, so the gap between the
training and the test accuracy measures how well the per-frame mapping from where the fingers stop
the strings to the pitch generalises to unseen pieces. Accuracy: argmax of the probe's frame logits
against the sounding pitch, over the frames where exactly one note sounds. Default data:
``experiment=demo``.
"""

from __future__ import annotations

import argparse

import hydra
import torch
from hydra import compose, initialize_config_dir

from violin_lightning import skeleton as sk
from violin_lightning.models.components.string_features import StringCoordinates
from violin_lightning.train import CONFIG_PATH


def gather(loader, n_batches: int, context: int, coords: StringCoordinates) -> tuple[torch.Tensor, torch.Tensor]:
    """Per valid frame: the features of frames t-K..t+K (edges repeated) and the frame roll [P]."""
    xs, ys = [], []
    for _, b in zip(range(n_batches), loader):
        f = torch.cat([coords.from_motion(b["motion"]).flatten(2), b["motion"][:, :, list(sk.BOW_POSE_ROWS)].flatten(2)], -1)
        n = f.shape[1]
        pad = torch.nn.functional.pad(f.transpose(1, 2), (context, context), mode="replicate").transpose(1, 2)
        stacked = torch.cat([pad[:, k : k + n] for k in range(2 * context + 1)], -1)
        xs.append(stacked[b["mask"]])
        ys.append(b["midi"][b["mask"]][:, 1])
    return torch.cat(xs), torch.cat(ys)


def accuracy(net: torch.nn.Module, x: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        p = net(x)
    single = y.sum(1) == 1
    return float((p[single].argmax(1) == y[single].argmax(1)).float().mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--context", type=int, default=0, help="frames of context on each side (default 0)")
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
    x_tr, y_tr = gather(dm.train_dataloader(), a.batches, a.context, coords)
    x_te, y_te = gather(dm.test_dataloader(), 10**9, a.context, coords)
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-3
    x_tr, x_te = (x_tr - mu) / sd, (x_te - mu) / sd
    net = torch.nn.Sequential(
        torch.nn.Linear(x_tr.shape[1], 256), torch.nn.GELU(), torch.nn.Linear(256, 256), torch.nn.GELU(),
        torch.nn.Linear(256, y_tr.shape[1]),
    )  # fmt: skip
    opt = torch.optim.AdamW(net.parameters(), 2e-3)
    for _ in range(a.steps):
        idx = torch.randint(0, len(x_tr), (512,))
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x_tr[idx]), y_tr[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    print(f"{len(x_tr)} training frames, {len(x_te)} test frames, context ±{a.context}")
    print(f"frame-pitch accuracy: train {accuracy(net, x_tr, y_tr):.3f}, test {accuracy(net, x_te, y_te):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
