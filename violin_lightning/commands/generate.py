"""``violin-generate``: an audio file and an M checkpoint in, a violinist playing it out.

    violin-generate audio="my take.flac" ckpt=runs/m/latest.ckpt performer=2 steps=50 mode=inpaint

A pipeline over the project's one way through: the checkpoint loader (:mod:`violin_lightning.checkpoints`),
the long-form sampler on ``M.sample`` (:mod:`violin_lightning.models.motion.longform`), the writers
(:mod:`violin_lightning.export`), the preview (:mod:`violin_lightning.render`) and the seam measure
(:mod:`violin_lightning.metrics.seams`).

**Input.** Any file librosa reads, any sample rate, mono or stereo (channels are averaged). The log-mel
is computed exactly as training computed it, with the data settings stored in M's checkpoint.

**Outputs** (in a temporary sibling folder renamed to ``out`` at the end, so a failure never leaves a
folder that looks complete): ``motion.npz``, ``motion.bvh``, ``transcription.mid`` (the notes the motion was
guided by: the default ``guide=t`` transcribes the audio with T, ``t_ckpt=...``), ``preview.mp4`` (with the
ffmpeg of ``imageio-ffmpeg`` or the one on PATH; without either, a ``preview.png`` contact sheet) with
``preview_frame.png``, and ``replay.wav`` /
``replay.mid``: the notes A reads from the generated motion, sonified, so one can hear whether the
motion plays the music.
"""

from __future__ import annotations

from violin_lightning import validate
from violin_lightning.commands import cli
from violin_lightning.generation import SILENCE_PEAK, GenerateError, generate

__all__ = ["SILENCE_PEAK", "GenerateError", "generate", "main"]


def _run(cfg) -> dict:
    cli.checked(validate.check_generate, cfg)
    return generate(cfg.audio, cfg.ckpt, cfg.out, performer=int(cfg.performer), sampler=cfg.sampler,
                    steps=int(cfg.steps),
                    eta=float(cfg.eta), mode=cfg.mode, overlap=float(cfg.overlap), seed=int(cfg.seed),
                    blend=float(cfg.get("blend", 0.0)),
                    device=str(cfg.device), a_ckpt=cfg.get("a_ckpt"), video=bool(cfg.video), window=cfg.get("window"),
                    batch_windows=int(cfg.batch_windows), camera=str(cfg.camera), postfilter=bool(cfg.postfilter),
                    overwrite=bool(cfg.overwrite), guide=str(cfg.guide), t_ckpt=cfg.get("t_ckpt"),
                    guide_mode=str(cfg.guide_mode), guide_rows=str(cfg.guide_rows), guide_midi=cfg.get("guide_midi"),
                    skeleton=str(cfg.get("skeleton", "planted")), smooth=float(cfg.get("smooth", 0.0)),
                    inpaint_join=str(cfg.get("inpaint_join", "fuse")), formats=cfg.get("formats"), rig=cfg.get("rig"),
                    root=str(cfg.get("root", "keep")), export_fps=cfg.get("export_fps"))  # fmt: skip


def main() -> None:
    """``violin-generate audio=... ckpt=...`` (Hydra; see ``conf/generate.yaml``)."""
    import hydra

    from violin_lightning.config import CONFIG_PATH

    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="generate")
    def _hydra_main(cfg) -> None:
        cli.run_one_output("violin-generate", cfg, _run, "folder")

    cli.hydra_command("violin-generate", "generate", validate.check_generate, _hydra_main)


if __name__ == "__main__":
    main()
