"""``make ablate``: the λ_ARD ablation, every arm branched from the same phase-1 checkpoint.

1. Phase 1 (λ_ARD = 0) runs once, up to ``callbacks.two_phase.switch_step``, unless its
   ``phase1-end.ckpt`` already exists (``--phase1 PATH`` names one explicitly).
2. The phase-2 arms are one Hydra multirun over ``model.lambda_ard`` (default: 0 and 1.0, docs/paper.md;
   ``--grid`` takes the {0, 0.1, 0.3, 1, 3} grid of ``hparams_search/lambda_grid``), each resumed
   from ``phase1-end.ckpt`` with its own λ.
3. ``violin-evaluate`` scores every arm on the test split into one Table-1 layout table, with the guided
   rows when T (``runs/t/latest.ckpt``, ``make train-t``) exists (:func:`guided_rows`).

Usage: ``python -m violin_lightning.commands.ablate experiment=demo [--lambdas 0,1.0] [hydra overrides]``.

On a cluster, ``hydra/launcher=submitit_slurm`` (docs/cluster.md) sends phase 1, each arm and the
evaluation as SLURM jobs (phase 1 and the evaluation as one-job multiruns). Every job is given absolute
paths (``paths.root_dir``, the phase-1 checkpoint, the sweep folder): none depends on its working directory.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from violin_lightning import utils
from violin_lightning.config import CONFIG_PATH
from violin_lightning.launcher import launcher_active, pin_paths

PAPER_LAMBDAS = "0,1.0"


def grid_lambdas() -> str:
    """The λ_ARD grid of ``conf/hparams_search/lambda_grid.yaml`` (the one place it is written)."""
    grid = OmegaConf.load(Path(CONFIG_PATH) / "hparams_search" / "lambda_grid.yaml")
    return str(grid.hydra.sweeper.params["model.lambda_ard"])


def _bin(name: str) -> str:
    exe = Path(sys.executable).parent / name
    return str(exe) if exe.exists() else name


def run(cmd: list[str]) -> None:
    print("+", " ".join(shlex.quote(c) for c in cmd), flush=True)
    subprocess.run(cmd, check=True)


def hydra_job(exe: str, overrides: list[str], out_dir: Path) -> list[str]:
    """The command of one Hydra run writing to ``out_dir``: a plain run, or, when ``overrides`` choose a
    launcher (``hydra/launcher=submitit_slurm``), a one-job multirun through it into the same folder."""
    if launcher_active(overrides):
        return [_bin(exe), "-m", *overrides, f"hydra.sweep.dir={out_dir}", "hydra.sweep.subdir=."]
    return [_bin(exe), *overrides, f"hydra.run.dir={out_dir}"]


def compose_m(overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
        return compose("train_m", overrides=[*overrides, "paths.output_dir=."])


def arm_name(lam: str) -> str:
    return f"M (λ_ARD={lam})" if float(lam) else "M (λ_ARD=0)"


def default_guide() -> dict:
    """The guide ``violin-generate`` follows by default (``conf/generate.yaml``: mode and rows)."""
    gen = OmegaConf.load(Path(CONFIG_PATH) / "generate.yaml")
    return {"source": "t", "mode": str(gen.guide_mode), "rows": str(gen.guide_rows)}


def default_skeleton() -> str:
    """What ``violin-generate`` makes of M's joints by default (``conf/generate.yaml``: skeleton)."""
    return str(OmegaConf.load(Path(CONFIG_PATH) / "generate.yaml").skeleton)


def guided_rows(arms: dict[str, Path], main_arm: str) -> dict:
    """The guided rows of the table: the default guided M (the main arm following T's guide with
    ``violin-generate``'s skeleton, as ``violin-generate`` does), the same with M's raw joints (what the
    skeleton changes), every other arm with the same guide (does L_ARD still help once M is guided?),
    the upper bound (the true MIDI's guide), the snap on the unguided M, and the snap on the mean pose
    (what the snap alone buys)."""
    from violin_lightning.models.guidance import guide_label

    guide, skel = default_guide(), default_skeleton()
    label = guide_label(**guide)
    ckpt = str(arms[main_arm].resolve())
    rows = {f"{main_arm} + {label}": {"ckpt": ckpt, "guide": guide, "skeleton": skel}}
    if skel != "raw":
        rows[f"{main_arm} + {label}, raw joints"] = {"ckpt": ckpt, "guide": guide, "skeleton": "raw"}
    rows |= {f"{k} + {label}": {"ckpt": str(v.resolve()), "guide": guide, "skeleton": skel} for k, v in arms.items()
             if k != main_arm}  # fmt: skip
    rows[f"{main_arm} + {guide_label(**guide | {'source': 'midi'})}"] = {"ckpt": ckpt,
            "guide": guide | {"source": "midi"},
                                                                         "skeleton": skel}  # fmt: skip
    snap = {"source": "t", "mode": "snap", "rows": "contact"}
    rows[f"{main_arm} + snap (T)"] = {"ckpt": ckpt, "guide": snap, "skeleton": skel}
    rows["Mean pose + snap (T)"] = {"ckpt": "mean", "guide": snap}
    return rows


def ablate(overrides: list[str], lambdas: str, phase1: Path | None = None, retrain: bool = False,
           evaluate: bool = True, guided: bool = True) -> Path:
    overrides = [o for o in pin_paths(overrides) if not o.startswith(("hydra.run.dir=", "hydra.sweep."))]
    cfg = compose_m(overrides)
    switch = int(cfg.callbacks.two_phase.switch_step)
    runs = Path(cfg.paths.runs_dir)
    phase1 = (Path(phase1) if phase1 else Path(cfg.callbacks.two_phase.link)).absolute()
    sweep = runs / "m" / "ablate" / time.strftime("%Y-%m-%d_%H-%M-%S")
    if retrain or not phase1.exists():
        print(f"phase 1: λ_ARD = 0 for {switch} steps -> {phase1}", flush=True)
        ov1 = [*overrides, f"trainer.max_steps={switch}", "model.lambda_ard=0", "link_name=null"]
        if launcher_active(overrides):
            run(hydra_job("violin-train-m", ov1, sweep / "phase1"))
        else:  # the run folder of a plain violin-train-m, as before
            run([_bin("violin-train-m"), *ov1])
        if not phase1.exists():
            raise FileNotFoundError(f"{phase1}: phase 1 finished but wrote no phase1-end checkpoint")
    else:
        print(f"phase 1: reusing {phase1}", flush=True)

    run([
        _bin("violin-train-m"), "-m", *overrides, f"model.lambda_ard={lambdas}", f"ckpt_path={phase1.resolve()}",
        "link_name=null", f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=lambda_ard_${model.lambda_ard}",
    ])  # fmt: skip
    arms = {}
    done = {float(c.parent.parent.name.removeprefix("lambda_ard_")): c
            for c in sweep.glob("lambda_ard_*/checkpoints/last.ckpt")}  # fmt: skip
    for lam in lambdas.split(","):
        arms[arm_name(lam)] = done.get(float(lam), sweep / f"lambda_ard_{lam}" / "checkpoints" / "last.ckpt")
    missing = [str(p) for p in arms.values() if not p.exists()]
    if missing:
        raise FileNotFoundError(f"arms without a last checkpoint: {missing}")
    # The experiment's own λ is "the" two-phase M: link it where train-m's runs go, for
    # `make generate` and `make evaluate`.
    main_arm = arm_name(next((lam for lam in lambdas.split(",") if float(lam) == float(cfg.model.lambda_ard)),
                             lambdas.split(",")[-1]))  # fmt: skip
    link = utils.link_stable(arms[main_arm], runs / "m" / "latest.ckpt")
    print(f"{main_arm}: {arms[main_arm]} (linked as {link})", flush=True)
    if evaluate:
        spec = sweep / "arms.yaml"
        rows: dict = {k: str(v.resolve()) for k, v in arms.items()}
        t_ckpt = runs / "t" / "latest.ckpt"
        if guided and t_ckpt.exists():
            rows |= guided_rows(arms, main_arm)
        else:
            print(f"guided rows: none ({'not asked for' if not guided else f'no T at {t_ckpt}; make train-t'})",
                  flush=True)
        OmegaConf.save(OmegaConf.create(rows), spec)
        run(hydra_job("violin-evaluate", [*overrides, f"ckpt={spec}", f"out={sweep / 'table'}"], sweep / "evaluate"))
    return sweep


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lambdas", default=PAPER_LAMBDAS, help=f"comma-separated λ_ARD arms (default {PAPER_LAMBDAS})")
    p.add_argument("--grid", action="store_true", help="use the sweep grid of hparams_search/lambda_grid")
    p.add_argument("--phase1", type=Path, default=None, help="an explicit phase1-end.ckpt to branch from")
    p.add_argument("--retrain-phase1", action="store_true", help="train phase 1 even if its checkpoint exists")
    p.add_argument("--no-evaluate", action="store_true", help="train the arms only")
    p.add_argument("--no-guided", action="store_true", help="leave the guided rows out of the table")
    p.add_argument("overrides", nargs="*", help="Hydra overrides for violin-train-m, e.g. experiment=demo")
    a = p.parse_intermixed_args(argv)  # options and Hydra overrides in any order
    os.environ.setdefault("HYDRA_FULL_ERROR", "1")
    sweep = ablate(a.overrides, grid_lambdas() if a.grid else a.lambdas, a.phase1, a.retrain_phase1, not a.no_evaluate,
                   not a.no_guided)
    print(f"ablation: {sweep}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
