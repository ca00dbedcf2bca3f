"""The bad-input matrix: every case is one clear message naming the option or file, raised before any
heavy work, with nothing written; the console scripts print it on one line and exit 2.

The validation functions are tested in-process (:data:`CASES`); a few subprocess tests check the
one-line output and exit code of each console script; a crafted checkpoint whose ``__reduce__``
writes a file is passed to every loader and never runs. ``docs/bad_input.md`` is this matrix,
rendered by :func:`render_table` (``python -m tests.test_bad_input`` rewrites it).
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch

from tests.tiny_models import write_audio
from violin_lightning import validate
from violin_lightning.commands import cli
from violin_lightning.errors import InputError

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "bad_input.md"
BIN = Path(sys.executable).parent


@dataclass(frozen=True)
class Case:
    command: str  # console script
    # its arguments; {tmp}, {m_ckpt}, {a_ckpt}, {t_ckpt}, {crafted}, {audio}, {file} are filled in
    args: tuple[str, ...]
    what: str  # the input, in words
    expect: str  # a part of the one-line message


HYDRA = {"violin-train-a": ("train_a", validate.check_train), "violin-train-m": ("train_m", validate.check_train),
         "violin-train-t": ("train_t", validate.check_train),
         "violin-evaluate": ("evaluate", validate.check_evaluate),
         "violin-generate": ("generate", validate.check_generate),
         "violin-transcribe": ("transcribe", validate.check_transcribe)}  # fmt: skip
GEN = ("audio={audio}", "ckpt={m_ckpt}", "out={tmp}/gen", "guide=none")
EVAL = ("ckpt={m_ckpt}", "a_ckpt={a_ckpt}", "data.window=24", "data.n_mels=16")
TRX = ("audio={audio}", "t_ckpt={t_ckpt}", "out={tmp}/notes.mid")

CASES: list[Case] = [
    # trainers
    Case("violin-train-a", ("model.d_model=-1",), "a negative width", "model.d_model must be >= 1, got -1"),
    Case("violin-train-a", ("model.n_heads=3",), "heads that do not divide the width",
         "model.d_model (32) must be divisible by model.n_heads (3)"),
    Case("violin-train-a", ("data.window=0",), "an empty window", "data.window must be >= 1, got 0"),
    Case("violin-train-a", ("data.window=4",), "a window no longer than the prefix",
         "data.window (4) must be longer than data.n_prev (4) frames"),
    Case("violin-train-a", ("data.batch_size=0",), "an empty batch", "data.batch_size must be >= 1, got 0"),
    Case("violin-train-a", ("model.dropout=1.5",), "dropout above 1", "model.dropout must be < 1, got 1.5"),
    Case("violin-train-a", ("trainer.max_steps=0",), "no training steps", "trainer.max_steps must be >= 1, got 0"),
    Case("violin-train-a", ("model.lr=0",), "a zero learning rate", "model.lr must be > 0, got 0"),
    Case("violin-train-a", ("data.fps=0",), "a zero frame rate", "data.fps must be >= 1, got 0"),
    Case("violin-train-a", ("data.pitch_max=40",), "a pitch range that ends before it starts",
         "data.pitch_max must be >= 55, got 40"),
    Case("violin-train-a", ("model.d_modl=64",), "a mistyped key", "Could not override 'model.d_modl'"),
    Case("violin-train-a", ("data=nope",), "an unknown config group option", "Could not find 'data/nope'"),
    Case("violin-train-a", ("ckpt_path={tmp}/missing.ckpt",), "a resume checkpoint that does not exist",
         "ckpt_path: checkpoint"),
    Case("violin-train-a", ("ckpt_path={crafted}",), "a crafted resume checkpoint", "was refused"),
    Case("violin-train-a", ("data=takes", "data.data_dir={tmp}/typo"), "recorded takes in a mistyped folder",
         "does not exist (data=takes reads recorded takes; nothing is synthesised)"),
    Case("violin-train-a", ("data=takes", "data.data_dir={tmp}"), "recorded takes in a folder without takes",
         "holds no takes"),
    Case("violin-train-a", ("data=takes",), "recorded takes with no folder given", "data.data_dir=... is required"),
    Case("violin-train-m", ("model.lambda_ard=-1",), "a negative λ_ARD", "model.lambda_ard must be >= 0, got -1"),
    Case("violin-train-m", ("model.timesteps=0",), "no diffusion steps", "model.timesteps must be >= 1, got 0"),
    Case("violin-train-m", ("model.compute_ard=true", "model.a_checkpoint={tmp}/none.ckpt"),
         "an A that does not exist", "does not exist; train A first"),
    Case("violin-train-m", ("model.compute_ard=true", "model.a_checkpoint={m_ckpt}"), "an M checkpoint given as A",
         "is an M (motion generator) checkpoint, not an A checkpoint"),
    Case("violin-train-m", ("ckpt_path={crafted}",), "a crafted resume checkpoint", "was refused"),
    Case("violin-train-m", ("ckpt_path={a_ckpt}",), "an A checkpoint to resume M from",
         "is an A (audio generator) checkpoint; violin-train-m resumes an M checkpoint"),
    Case("violin-train-a", ("test=maybe",), "a flag that is not a boolean", "test must be true or false, got 'maybe'"),
    Case("violin-train-a", ("trainer.devices=3",), "a global batch that 3 processes cannot share",
         "trainer.devices=3 x trainer.num_nodes=1 x trainer.accumulate_grad_batches=1 = 3 does not divide it"),
    Case("violin-train-m", ("model.val_sampler_steps=0",), "no validation sampling steps",
         "model.val_sampler_steps must be >= 1, got 0"),
    Case("violin-train-t", ("model.attention=sparse",), "an unknown way to compute the attention",
         "model.attention must be one of masked, banded; got 'sparse'"),
    Case("violin-train-t", ("model.dropout_kind=fast",), "an unknown dropout",
         "model.dropout_kind must be one of torch, bytes; got 'fast'"),
    Case("violin-train-t", ("model.attention=banded", "model.attn_window=null"), "banded attention without a band",
         "model.attention=banded needs model.attn_window"),
    Case("violin-train-t", ("data.renderings=-1",), "a negative number of renderings",
         "data.renderings must be >= 0, got -1"),
    Case("violin-train-t", ("data.plain_share=1.5",), "a share of the takes' own audio above 1",
         "data.plain_share must be <= 1, got 1.5"),
    # evaluate
    Case("violin-evaluate", (*EVAL, "n_windows=-1"), "a negative window count", "n_windows must be >= 1, got -1"),
    Case("violin-evaluate", (*EVAL, "steps=0"), "no sampling steps", "steps must be >= 1, got 0"),
    Case("violin-evaluate", (*EVAL, "steps=5000"), "more DDIM steps than M's timesteps",
         "steps=5000 is outside 1..40, the diffusion timesteps M checkpoint"),
    Case("violin-evaluate", (*EVAL, "sampler=ddpm", "steps=0"), "no DDPM steps", "steps must be >= 1, got 0"),
    Case("violin-evaluate", (*EVAL, "sampler=ddpm", "steps=5000"), "more DDPM steps than M's timesteps",
         "was trained with; sampler=ddpm respaces them to steps (steps=40: the full chain)"),
    Case("violin-evaluate", (*EVAL, "sampler=foo"), "an unknown sampler",
         "sampler must be one of ddim, ddpm; got 'foo'"),
    Case("violin-evaluate", (*EVAL, "eta=-1"), "a negative eta", "eta must be >= 0, got -1"),
    Case("violin-evaluate", (*EVAL, "eta=2"), "an eta above DDPM's variance", "eta must be <= 1, got 2"),
    Case("violin-evaluate", (*EVAL, "smooth=-1"), "a negative post-filter width", "smooth must be >= 0, got -1"),
    Case("violin-evaluate", (*EVAL, "seeds=[]"), "no seeds", "seeds must hold at least one seed"),
    Case("violin-evaluate", (*EVAL, "device=foo"), "an unknown device", "device: device 'foo' is not a device name"),
    Case("violin-evaluate", ("ckpt={tmp}/missing.ckpt",), "an M checkpoint that does not exist",
         "ckpt (M): M checkpoint"),
    Case("violin-evaluate", ("ckpt={a_ckpt}",), "an A checkpoint given as M",
         "is an A (audio generator) checkpoint, not an M checkpoint"),
    Case("violin-evaluate", ("ckpt={crafted}",), "a crafted M checkpoint", "was refused"),
    Case("violin-evaluate", ("ckpt={m_ckpt}", "a_ckpt={m_ckpt}"), "an M checkpoint given as A", "a_ckpt: "),
    Case("violin-evaluate", ("ckpt={m_ckpt}", "a_ckpt={crafted}"), "a crafted A checkpoint", "was refused"),
    Case("violin-evaluate", ("ckpt={m_ckpt}", "judge_a_ckpt={crafted}"), "a crafted judge checkpoint", "was refused"),
    Case("violin-evaluate", ("ckpt={m_ckpt}", "a_ckpt={a_ckpt}"),
         "an M trained on other data (16 mel bins, the data 128)",
         "was trained with n_mels=16 but the data has n_mels=128"),
    Case("violin-evaluate", ("ckpt={m_ckpt}", "data.window=24", "data.n_mels=16"), "no A for the ARD column",
         "the ARD column needs A"),
    Case("violin-evaluate", (*EVAL, "steps=10", "data.data_dir={tmp}/typo"), "a mistyped data folder",
         "holds no takes; evaluation never synthesises data"),
    # generate
    Case("violin-generate", ("ckpt={m_ckpt}",), "no audio file", "audio=... is required"),
    Case("violin-generate", ("audio={tmp}/missing.wav", "ckpt={m_ckpt}"), "an audio file that does not exist",
         "audio: audio file"),
    Case("violin-generate", ("audio={file}", "ckpt={m_ckpt}", "out={tmp}/gen", "guide=none"),
         "a file that is not audio", "could not be read"),
    Case("violin-generate", ("audio={audio}", "ckpt={m_ckpt}", "out={tmp}/gen", "t_ckpt={tmp}/none.ckpt"),
         "a transcriber that does not exist", "T checkpoint"),
    Case("violin-generate", ("audio={audio}", "ckpt={m_ckpt}", "out={tmp}/gen", "t_ckpt={m_ckpt}"),
         "an M checkpoint given as T", "is an M (motion generator) checkpoint, not a T checkpoint"),
    Case("violin-generate", (*GEN[:3], "guide=foo"), "an unknown guide source",
         "guide must be one of t, tracker, midi, none"),
    Case("violin-generate", (*GEN, "guide_mode=foo"), "an unknown guide mode",
         "guide.mode must be one of constrain, snap"),
    Case("violin-generate", (*GEN, "steps=0"), "no sampling steps", "steps must be >= 1, got 0"),
    Case("violin-generate", (*GEN, "steps=5000"), "more DDIM steps than M's timesteps",
         "steps=5000 is outside 1..40, the diffusion timesteps M checkpoint"),
    Case("violin-generate", (*GEN, "sampler=ddpm", "steps=41"), "more DDPM steps than M's timesteps",
         "was trained with; sampler=ddpm respaces them to steps (steps=40: the full chain)"),
    Case("violin-generate", (*GEN, "eta=-3"), "a negative eta", "eta must be >= 0, got -3"),
    Case("violin-generate", (*GEN, "eta=2"), "an eta above DDPM's variance", "eta must be <= 1, got 2"),
    Case("violin-generate", (*GEN, "video=maybe"), "a flag that is not a boolean",
         "video must be true or false, got 'maybe'"),
    Case("violin-generate", (*GEN, "overwrite=please"), "an overwrite that is not a boolean",
         "overwrite must be true or false, got 'please'"),
    Case("violin-generate", (*GEN, "device=mps"), "a device this machine lacks (MPS)", "Apple's MPS is not available"),
    Case("violin-generate", (*GEN, "window=100000"), "a window longer than M was trained on",
         "window=100000 is longer than the 24 frames M checkpoint"),
    Case("violin-generate", ("audio={low_rate}", *GEN[1:]), "audio sampled at 8 kHz",
         "is sampled at 8000 Hz; at least 16000 Hz is needed"),
    Case("violin-generate", (*GEN, "camera=foo"), "an unknown camera", "camera must be one of"),
    Case("violin-generate", (*GEN, "mode=foo"), "an unknown long-form mode",
         "mode must be one of autoregressive, inpaint"),
    Case("violin-generate", (*GEN, "overlap=0.7"), "an overlap over half a window", "overlap must be <= 0.5, got 0.7"),
    Case("violin-generate", (*GEN, "blend=0.7"), "a cross-fade over half a window", "blend must be <= 0.5, got 0.7"),
    Case("violin-generate", (*GEN, "smooth=-2"), "a negative post-filter width", "smooth must be >= 0, got -2"),
    Case("violin-generate", (*GEN, "mode=inpaint", "inpaint_join=average"), "an unknown way to join overlaps",
         "inpaint_join must be one of fuse, impose"),
    Case("violin-generate", (*GEN, "formats=[npz,fbx]"), "an unknown output format",
         "formats: unknown format 'fbx'; the formats are npz, bvh, c3d, trc"),
    Case("violin-generate", (*GEN, "rig=maya"), "an unknown rig preset",
         "rig must be one of violin_lightning, mixamo; got 'maya'"),
    Case("violin-generate", (*GEN, "export_fps=0"), "a frame rate of 0 for the exported files",
         "export_fps must be > 0, got 0"),
    Case("violin-generate", (*GEN, "export_fps=-24"), "a negative frame rate for the exported files",
         "export_fps must be > 0, got -24"),
    Case("violin-generate", (*GEN, "root=walk"), "an unknown root motion", "root must be one of keep, in_place"),
    Case("violin-generate", (*GEN, "window=0"), "an empty window", "window must be >= 1, got 0"),
    Case("violin-generate", (*GEN, "window=2"), "a window shorter than the previous frames", "window=2 is too short"),
    Case("violin-generate", (*GEN, "batch_windows=0"), "no windows per round", "batch_windows must be >= 1, got 0"),
    Case("violin-generate", (*GEN, "performer=1.7"), "a fractional performer", "performer must be an integer, got 1.7"),
    Case("violin-generate", (*GEN, "performer=5"), "a performer M does not know", "performer 5 is outside 0..1"),
    Case("violin-generate", (*GEN, "a_ckpt={m_ckpt}"), "an M checkpoint given as A",
         "is an M (motion generator) checkpoint, not an A checkpoint"),
    Case("violin-generate", ("audio={audio}", "ckpt={crafted}", "out={tmp}/gen", "guide=none"),
         "a crafted M checkpoint", "was refused"),
    Case("violin-generate", (*GEN, "a_ckpt={crafted}"), "a crafted A checkpoint", "was refused"),
    Case("violin-generate", ("audio={audio}", "ckpt={m_ckpt}", "out={file}/sub", "guide=none"),
         "an output folder under a file", "cannot be created"),
    Case("violin-generate", ("audio={audio}", "ckpt={m_ckpt}", "out={tmp}", "guide=none"),
         "an output folder that is not empty", "exists and is not empty"),
    Case("violin-generate", ("audio={audio}", "ckpt={m_ckpt}", "out={tmp}", "guide=none", "overwrite=true"),
         "overwrite=true on the folder that holds the audio", "overwrite=true would replace"),
    Case("violin-generate", ("audio={audio}", "ckpt={m_ckpt}", "out=", "guide=none", "overwrite=true"),
         "an empty output folder name", "out must name the output folder, got ''"),
    # transcribe
    Case("violin-transcribe", (), "no audio file", "audio=... is required"),
    Case("violin-transcribe", ("audio={tmp}/missing.wav", *TRX[1:]), "an audio file that does not exist",
         "audio: audio file"),
    Case("violin-transcribe", ("audio={file}", *TRX[1:]), "a file that is not audio", "could not be read"),
    Case("violin-transcribe", (*TRX, "source=foo"), "an unknown transcriber",
         "source must be one of t, tracker; got 'foo'"),
    Case("violin-transcribe", ("audio={audio}", "out={tmp}/notes.mid"), "no T checkpoint", "T checkpoint"),
    Case("violin-transcribe", ("audio={audio}", "out={tmp}/notes.mid", "t_ckpt={m_ckpt}"),
         "an M checkpoint given as T", "is an M (motion generator) checkpoint, not a T checkpoint"),
    Case("violin-transcribe", ("audio={audio}", "out={tmp}/notes.mid", "t_ckpt={crafted}"), "a crafted T checkpoint",
         "was refused"),
    Case("violin-transcribe", (*TRX, "window=0"), "an empty window", "window must be >= 1, got 0"),
    Case("violin-transcribe", (*TRX, "window=100000"), "a window longer than T was trained on",
         "window=100000 is longer than the"),
    Case("violin-transcribe", (*TRX, "overwrite=please"), "an overwrite that is not a boolean",
         "overwrite must be true or false, got 'please'"),
    Case("violin-transcribe", ("audio={audio}", "t_ckpt={t_ckpt}", "out="), "an empty output file name",
         "out must name the output MIDI file, got ''"),
    Case("violin-transcribe", ("audio={low_rate}", *TRX[1:]), "audio sampled at 8 kHz",
         "is sampled at 8000 Hz; at least 16000 Hz is needed"),
    Case("violin-transcribe", (*TRX[:2], "source=tracker", "fps=0"), "a zero tracker frame rate",
         "fps must be > 0, got 0"),
    Case("violin-transcribe", ("audio={audio}", "t_ckpt={t_ckpt}", "out={tmp}/notes.wav"),
         "an output that is not a MIDI file", "must end in .mid or .midi"),
    Case("violin-transcribe", ("audio={audio}", "t_ckpt={t_ckpt}", "out={tmp}"), "an output that is a folder",
         "is a folder; name the MIDI file to write"),
    Case("violin-transcribe", ("audio={audio}", "t_ckpt={t_ckpt}", "out={file}/notes.mid"), "an output under a file",
         "cannot be created"),
    Case("violin-transcribe", ("audio={audio}", "t_ckpt={t_ckpt}", "out={midi}"), "an output file that exists",
         "exists; choose another out=... or overwrite=true"),
    Case("violin-transcribe", ("audio={short}", *TRX[1:]), "audio shorter than 4 frames", "at least 4 frames"),
    # prepare
    Case("violin-prepare", ("--data-dir", "{tmp}", "--fps", "0"), "a zero frame rate", "--fps must be >= 1, got 0"),
    Case("violin-prepare", ("--data-dir", "{tmp}", "--n-mels", "0"), "no mel bins", "--n-mels must be >= 1, got 0"),
    Case("violin-prepare", ("--data-dir", "{tmp}/missing"), "a data folder that does not exist",
         "does not exist or is not a folder"),
    Case("violin-prepare", ("--data-dir", "{tmp}", "--val-fraction", "0.6", "--test-fraction", "0.5"),
         "split fractions that leave no training data", "must be < 1"),
    Case("violin-prepare", ("--data-dir", "{tmp}/partial"), "a take folder without meta.json",
         "has motion.npz but no meta.json"),
    Case("violin-prepare", ("--data-dir", "{tmp}", "--n-mels", "5000"), "more mel bands than the spectrum resolves",
         "--n-mels 5000: "),
    # import
    Case("violin-import", ("{recording}", "--out", "{file}"), "an output folder that is a file", "--out: "),
    Case("violin-import", ("{recording}", "--out", "{tmp}/imported", "--max-gap-frames", "-1"),
         "a negative gap length", "--max-gap-frames must be >= 0, got -1"),
    Case("violin-import", ("{recording}", "--out", "{tmp}/imported", "--fps", "0"), "a zero frame rate",
         "--fps must be >= 1, got 0"),
    Case("violin-import", ("{recording}", "--out", "{tmp}/imported", "--max-fill-error-mm", "0"),
         "no fill error allowed", "--max-fill-error-mm must be > 0, got 0"),
    Case("violin-import", ("{recording}", "--out", "{tmp}/imported", "--forward", "+w"), "a forward axis that is none",
         "--forward: bad axis '+w'"),
    Case("violin-import", ("{recording}", "--out", "{tmp}/imported", "--up", "+y", "--forward=-y"),
         "a forward axis along the up axis", "--forward: '-y' lies along the up axis (--up +y)"),
    # synth
    Case("violin-synth", ("{tmp}/synth", "--pieces", "0"), "no pieces", "--pieces must be >= 1, got 0"),
    Case("violin-synth", ("{tmp}/synth", "--fps", "0"), "a zero frame rate", "--fps must be >= 1, got 0"),
    Case("violin-synth", ("{tmp}/synth", "--seconds", "-1"), "a negative length", "--seconds must be > 0, got -1"),
    Case("violin-synth", ("{file}/synth",), "an output folder under a file", "cannot be created"),
]  # fmt: skip


class Evil:
    """Pickles to ``os.system("touch <marker>")``: loading it with a full unpickler runs that."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def env(tmp_path_factory, m_ckpt, a_ckpt, t_ckpt):
    tmp = tmp_path_factory.mktemp("bad input")
    marker = tmp / "PWNED"
    crafted = tmp / "crafted.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": Evil(marker)}, crafted)
    (tmp / "not_audio.txt").write_text("hello")
    (tmp / "partial").mkdir()
    np.savez(tmp / "partial" / "motion.npz", joints=np.zeros((2, 73, 3)))
    audio = write_audio(tmp / "in.wav", 0.5)
    short = write_audio(tmp / "short.wav", 0.05)
    low_rate = write_audio(tmp / "low_rate.wav", 0.5, sr=8000)
    (tmp / "exists.mid").write_bytes(b"")
    (tmp / "take.trc").write_text("")  # a recording by its name: the options are refused before it is read
    return {"tmp": tmp, "marker": marker, "crafted": crafted, "m_ckpt": m_ckpt, "a_ckpt": a_ckpt, "t_ckpt": t_ckpt,
            "audio": audio, "short": short, "low_rate": low_rate, "midi": tmp / "exists.mid",
            "file": tmp / "not_audio.txt", "recording": tmp / "take.trc"}  # fmt: skip


def _fill(args: tuple[str, ...], env: dict) -> list[str]:
    return [a.format(**{k: str(v) for k, v in env.items()}) for a in args]


def _run_in_process(case: Case, env: dict) -> str:
    """The case's message: validation on the composed config, then the command's run in-process (for
    what is found only after loading); raises AssertionError if nothing is refused."""
    args = _fill(case.args, env)
    with pytest.raises((InputError, SystemExit)) as info:
        if case.command in HYDRA:
            name, check = HYDRA[case.command]
            base = [] if case.command in ("violin-generate", "violin-transcribe") else ["experiment=smoke"]
            cfg = cli.compose_command_line(name, [*base, f"paths.root_dir={env['tmp']}", *args])
            cli.checked(check, cfg)
            _run_after_checks(case.command, cfg)
        elif case.command == "violin-prepare":
            from violin_lightning.commands.prepare import main

            _argparse_exit(main(args))
        elif case.command == "violin-import":
            from violin_lightning.commands.import_recordings import main

            _argparse_exit(main(args))
        else:
            from violin_lightning.commands.synth import main

            _argparse_exit(main(args))
    return str(info.value)


def _argparse_exit(code: int) -> None:
    if code != 0:
        raise SystemExit(code)


def _run_after_checks(command: str, cfg) -> None:
    if command == "violin-generate":
        from violin_lightning.commands import generate

        generate._run(cfg)
    elif command == "violin-evaluate":
        from violin_lightning.commands import evaluate

        evaluate.evaluate(cfg)
    elif command == "violin-transcribe":
        from violin_lightning.commands import transcribe

        transcribe._run(cfg)


@pytest.mark.parametrize("case", CASES, ids=[f"{c.command[7:]}: {c.what}" for c in CASES])
def test_bad_input_is_refused_with_one_clear_message(case, env, capsys, monkeypatch):
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)  # the MPS row, on a Mac too
    before = sorted(p.name for p in env["tmp"].iterdir())
    msg = _run_in_process(case, env)
    if msg in ("2", "1"):  # an argparse command: the message is on stderr
        assert msg == "2"
        msg = capsys.readouterr().err.strip()
        assert msg.count("\n") == 0 and msg.startswith(f"{case.command}: error: ")
    assert case.expect in msg, msg
    assert sorted(p.name for p in env["tmp"].iterdir()) == before  # nothing written
    assert not env["marker"].exists()


def test_check_compatible_names_both_performer_counts(m_ckpt):
    from violin_lightning import checkpoints

    class Data:
        fps, pitch_min, pitch_max, n_prev, window, n_performers = 30, 55, 102, 4, 24, 6
        feature_cfg = {"n_mels": 16}

    with pytest.raises(InputError, match="knows 2 performers but the data has 6"):
        validate.check_compatible(checkpoints.load_m(m_ckpt), Data(), "M")


def test_check_steps_holds_both_samplers_to_the_timesteps_m_was_trained_with():
    """DDPM's steps (the timesteps its chain is respaced to) lie in 1..T like DDIM's: one line each,
    naming the option, the range and the checkpoint; 1 and T pass."""
    from types import SimpleNamespace

    m = SimpleNamespace(hparams=SimpleNamespace(timesteps=40))
    for sampler in ("ddim", "ddpm"):
        for ok in (1, 17, 40):
            validate.check_steps(sampler, ok, m, "M checkpoint m.ckpt")
        for bad in (0, 41, -3):
            with pytest.raises(InputError) as info:
                validate.check_steps(sampler, bad, m, "M checkpoint m.ckpt")
            msg = str(info.value)
            assert msg.startswith(f"steps={bad} is outside 1..40, the diffusion timesteps M checkpoint "
                                  f"m.ckpt was trained with")
            assert "\n" not in msg and (("sampler=ddpm respaces them" in msg) == (sampler == "ddpm"))


def _script(command: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    exe = [str(BIN / command)] if command.startswith("violin-") else [sys.executable, *command.split()]
    return subprocess.run([*exe, *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_a_crafted_checkpoint_never_runs_in_any_loader(env, tmp_path):
    """The crafted file goes to every loader: each command exits 2 with one line; the file's code
    never runs (its marker file is never written)."""
    from violin_lightning import checkpoints
    from violin_lightning.models.audio_generator import AudioGeneratorModule

    for load in (AudioGeneratorModule.load_frozen, checkpoints.load_a, checkpoints.load_m):
        with pytest.raises(InputError, match="was refused"):
            load(env["crafted"])
    c = str(env["crafted"])
    runs = [
        ("violin-generate", [f"audio={env['audio']}", f"ckpt={c}", f"out={tmp_path}/g1", "guide=none"]),
        ("violin-generate",
         [f"audio={env['audio']}", f"ckpt={env['m_ckpt']}", f"a_ckpt={c}", f"out={tmp_path}/g2", "guide=none"]),
        ("violin-generate", [f"audio={env['audio']}", f"ckpt={env['m_ckpt']}", f"t_ckpt={c}", f"out={tmp_path}/g3"]),
        ("violin-transcribe", [f"audio={env['audio']}", f"t_ckpt={c}", f"out={tmp_path}/t.mid"]),
        ("violin-evaluate", [f"ckpt={c}", f"paths.root_dir={tmp_path}"]),
        ("violin-evaluate", [f"ckpt={env['m_ckpt']}", f"a_ckpt={c}", f"paths.root_dir={tmp_path}"]),
        ("violin-evaluate", [f"ckpt={env['m_ckpt']}", f"judge_a_ckpt={c}", f"paths.root_dir={tmp_path}"]),
        ("violin-train-a", ["experiment=smoke", f"paths.root_dir={tmp_path}", f"ckpt_path={c}"]),
        ("violin-train-m", ["experiment=smoke", f"paths.root_dir={tmp_path}", f"ckpt_path={c}"]),
        ("violin-evaluate", [f"ckpt={c}", "protocol=takes", f"paths.root_dir={tmp_path}"]),
    ]  # fmt: skip
    for command, args in runs:
        out = _script(command, args, tmp_path)
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert out.returncode == 2, (command, out.stderr[-1500:])
        assert len(lines) == 1 and "was refused" in lines[0] and lines[0].split(":")[0] in command, (command, lines)
        assert not env["marker"].exists(), command
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no run dirs, no data


@pytest.mark.parametrize("command, args, expect", [
    ("violin-train-a", ["experiment=smoke", "model.d_model=-1"], "model.d_model must be >= 1"),
    ("violin-train-m", ["experiment=smoke", "model.d_modl=3"], "Could not override 'model.d_modl'"),
    ("violin-evaluate", ["n_windows=-1"], "n_windows must be >= 1"),
    ("violin-generate", [], "audio=... is required"),
    ("violin-transcribe", [], "audio=... is required"),
    ("violin-prepare", ["--data-dir", ".", "--fps", "0"], "--fps must be >= 1"),
    ("violin-synth", ["out", "--pieces", "0"], "--pieces must be >= 1"),
])  # fmt: skip
def test_console_scripts_print_one_line_and_exit_2(command, args, expect, tmp_path):
    out = _script(command, [*args, *([f"paths.root_dir={tmp_path}"] if command[7] in "tge" else [])], tmp_path)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2 and len(lines) == 1, out.stderr[-1500:]
    assert lines[0].startswith(f"{command}: error: ") and expect in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_training_on_a_take_the_cache_cannot_prepare_is_one_line_and_leaves_no_run(tmp_path):
    """A corrupt motion.npz in recorded takes: violin-prepare's one line naming the take, exit 2, and the
    run folder (which holds no checkpoint yet) removed."""
    import json

    take = tmp_path / "takes" / "p0_piece"
    take.mkdir(parents=True)
    (take / "motion.npz").write_bytes(b"not a zip file")
    write_audio(take / "audio.wav", 1.0, sr=24000, stereo=False)
    (take / "score.mid").write_bytes(b"")
    (take / "meta.json").write_text(json.dumps({"performer": "p0", "piece": "piece", "fps": 30, "sample_rate": 24000}))
    out = _script("violin-train-a", ["experiment=smoke", f"paths.root_dir={tmp_path}", "data=takes",
                                     f"data.data_dir={tmp_path / 'takes'}"], tmp_path)  # fmt: skip
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("violin-train-a: error: ")]
    assert out.returncode == 2, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and len(errors) == 1 and lines[-1] == errors[0], out.stderr[-2000:]
    assert "p0_piece" in errors[0] and "the run folder" in errors[0] and "was removed" in errors[0], errors
    runs = tmp_path / "runs"
    left = [p for p in runs.rglob("*") if p.is_file() and p.suffix != ".log"] if runs.exists() else []
    assert not left, list(runs.rglob("*"))


def test_unusual_but_valid_audio_works_with_a_warning(m_ckpt, tmp_path, monkeypatch):
    """8-bit, 96 kHz stereo and silent audio generate motion; the user hears of what is unusual. A
    WAV whose header claims more samples than it holds is read with a warning that says so."""
    from violin_lightning.commands import generate

    monkeypatch.setattr("shutil.which", lambda name: None)
    t = np.arange(int(0.6 * 96000)) / 96000
    y = 0.2 * np.sin(2 * np.pi * 440 * t)
    sf.write(tmp_path / "hi.wav", np.stack([y, y], 1), 96000)
    sf.write(tmp_path / "u8.wav", y[::4], 24000, subtype="PCM_U8")
    sf.write(tmp_path / "silent.wav", 0 * y, 96000)
    for name in ("hi.wav", "u8.wav", "silent.wav"):
        r = generate.generate(tmp_path / name, m_ckpt, tmp_path / f"out-{name}", steps=2, video=False, progress=False)
        assert (tmp_path / f"out-{name}" / "motion.npz").is_file() and r["n_frames"] == 18
        assert any("silent" in m for m in r["messages"]) == (name == "silent.wav")
    long = tmp_path / "truncated.wav"
    sf.write(long, y[:48000], 96000, subtype="PCM_16")
    data = long.read_bytes()
    header = bytearray(data[:44])
    header[40:44] = (96000 * 2 * 3600).to_bytes(4, "little")  # the data chunk claims an hour
    long.write_bytes(bytes(header) + data[44:])
    with pytest.warns(UserWarning, match="header claims 3600.0 s but it holds 0.50 s"):
        generate.generate(long, m_ckpt, tmp_path / "out-truncated", steps=2, video=False, progress=False)


def test_recordings_outside_the_trained_ranges_are_fixed_or_reported_with_a_warning():
    """check_recording: anti-phase stereo is read from one channel, a DC offset is removed, a level
    beyond the trained ones is scaled to -6 dBFS, clipping is reported; audio inside the ranges is the
    same array, with no warning."""
    import warnings

    from violin_lightning.data.features import REFERENCE_PEAK, check_recording

    sr = 24000
    t = np.arange(sr) / sr
    y = (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)
    for fine in (y, np.stack([y, 0.5 * y], 1), (0.05 * y).astype(np.float32)):  # 0.05 x: -36.5 dBFS, still trained
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert check_recording(fine, sr, "f.wav") is fine
    with pytest.warns(UserWarning, match="channels cancel when mixed to mono") as w:
        out = check_recording(np.stack([y, -y], 1), sr, "f.wav")
    assert len(w) == 1 and out.shape == y.shape and np.array_equal(out, y)
    with pytest.warns(UserWarning, match=r"a DC offset of \+0\.300 .*removed"):
        out = check_recording(y + 0.3, sr, "f.wav")
    assert abs(float(out.mean())) < 1e-6 and np.allclose(out, y, atol=1e-6)
    with pytest.warns(UserWarning, match=r"peak is \+43\.5 dBFS, above full scale; scaled to -6 dBFS") as w:
        out = check_recording(500 * y, sr, "f.wav")
    assert len(w) == 1  # a float file beyond full scale is hot, not clipped
    assert float(np.abs(out).max()) == pytest.approx(REFERENCE_PEAK, rel=1e-6)
    with pytest.warns(UserWarning, match="under the quietest level T trained on"):
        out = check_recording((1e-3 * y).astype(np.float32), sr, "f.wav")  # -70 dBFS
    assert float(np.abs(out).max()) == pytest.approx(REFERENCE_PEAK, rel=1e-6)
    with pytest.warns(UserWarning, match=r"% of its samples sit flat at full scale \(clipped\)"):
        check_recording(np.clip(8 * y, -1, 1), sr, "f.wav")
    with pytest.raises(InputError, match="f.wav is sampled at 11025 Hz; at least 16000 Hz"):
        check_recording(y, 11025, "f.wav")


@pytest.fixture(scope="module")
def two_pieces(tmp_path_factory):
    """The synthetic violinist's audio of one 12 s piece, its MIDI, and the MIDI of another piece as long."""
    from violin_lightning.data.score.melody import generate_melody
    from violin_lightning.data.synthetic import synthesize_take

    tmp = tmp_path_factory.mktemp("two pieces")
    takes = [synthesize_take(generate_melody(seed, 12.0, name=f"m{seed}"), 0, seed, fps=30) for seed in (5, 6)]
    sf.write(tmp / "piece.wav", takes[0].audio, takes[0].sample_rate)
    for name, take in zip(("piece.mid", "other.mid"), takes):
        take.midi.write(str(tmp / name))
    return {"audio": tmp / "piece.wav", "midi": tmp / "piece.mid", "other": tmp / "other.mid",
            "n_frames": takes[0].n_frames, "sr": takes[0].sample_rate, "y": takes[0].audio}  # fmt: skip


def test_a_guide_midi_of_another_piece_is_named_with_the_onset_correlation(two_pieces, m_ckpt, tmp_path, monkeypatch):
    """A MIDI of another piece as long as the audio: every note can be played, so only the onsets tell, and
    violin-generate names the notes dropped and the correlation of the MIDI's onsets with the audio's. The
    recording's own MIDI is silent, in the guide and through violin-generate."""
    import warnings

    import pretty_midi

    from violin_lightning.commands import generate
    from violin_lightning.data.features import notes_array
    from violin_lightning.data.guide import MIN_ONSET_CORRELATION, onset_correlation
    from violin_lightning.models.guidance import guide_for_audio

    p = two_pieces
    own = onset_correlation(notes_array(pretty_midi.PrettyMIDI(str(p["midi"])))[:, 0], p["y"], p["sr"],
                            p["n_frames"] / 30)  # fmt: skip
    other = onset_correlation(notes_array(pretty_midi.PrettyMIDI(str(p["other"])))[:, 0], p["y"], p["sr"],
                              p["n_frames"] / 30)  # fmt: skip
    assert own >= MIN_ONSET_CORRELATION + 0.1 and other <= MIN_ONSET_CORRELATION - 0.1, (own, other)
    args = ("midi", p["y"], p["sr"], None, 30.0, None)
    with pytest.warns(UserWarning, match=r"guide_midi: .*other\.mid: all \d+ of its notes can be played over the "
                                         r"audio's 1\d\.\d s \(0 dropped\), but its onsets correlate -?0\.\d\d with "
                                         r"the audio's \(librosa's onset detector; under 0\.3") as w:
        guide_for_audio(*args, midi=p["other"], n_frames=p["n_frames"])
    assert len(w) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        guide_for_audio(*args, midi=p["midi"], n_frames=p["n_frames"])
    monkeypatch.setattr("shutil.which", lambda name: None)
    for midi, warned in ((p["other"], True), (p["midi"], False)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            generate.generate(p["audio"], m_ckpt, tmp_path / midi.stem, steps=2, video=False, progress=False,
                              guide="midi", guide_midi=midi)  # fmt: skip
        named = [str(c.message) for c in caught if "onsets correlate" in str(c.message)]
        assert len(named) == int(warned) and (tmp_path / midi.stem / "motion.npz").is_file(), named


def test_a_guide_midi_that_does_not_fit_the_audio_is_a_warning(tmp_path):
    """A MIDI file of another (longer) piece: the notes past the audio's end are dropped, and the user
    is told how many, not only in the repairs of the guide."""
    import pretty_midi

    from violin_lightning.models.guidance import guide_for_audio

    pm = pretty_midi.PrettyMIDI()
    inst = pretty_midi.Instrument(program=40)
    inst.notes = [pretty_midi.Note(80, 67 + i % 5, 0.5 * i, 0.5 * i + 0.4) for i in range(40)]  # 20 s of notes
    pm.instruments.append(inst)
    pm.write(str(tmp_path / "other.mid"))
    with pytest.warns(UserWarning, match=r"only \d+ of its 40 notes can be played over the audio's 4\.0 s \(\d+ "
                                         r"dropped\)"):
        guide, notes, _ = guide_for_audio("midi", None, 24000, None, 30.0, None, midi=tmp_path / "other.mid",
                                          n_frames=120)
    assert 0 < len(notes) < 10
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same file over audio as long as it: no warning
        guide_for_audio("midi", None, 24000, None, 30.0, None, midi=tmp_path / "other.mid", n_frames=30 * 21)


def test_a_reading_that_does_not_match_the_audio_is_named():
    """Ten plucked notes: 10 read is fine, 52 (what T read from 8 kHz audio) or none is named; silence
    read as silence is fine."""
    from violin_lightning.models.guidance import reading_mismatch

    sr = 24000
    t = np.arange(sr // 2) / sr
    pluck = np.sin(2 * np.pi * 440 * t) * np.exp(-t / 0.08)
    y = np.concatenate([np.concatenate([pluck, np.zeros(sr // 4)]) for _ in range(10)]).astype(np.float32) * 0.3
    assert reading_mismatch(10, y, sr) is None
    assert "52 notes were read where the audio has" in reading_mismatch(52, y, sr)
    assert "no note was read from audio that sounds" in reading_mismatch(0, y, sr)
    assert reading_mismatch(0, np.zeros(sr, np.float32), sr) is None


def render_table() -> str:
    """``docs/bad_input.md``: the matrix as a table (command, input, message)."""
    rows = [f"| `{c.command}` | {c.what} | `{' '.join(c.args)}` | {c.expect} |" for c in CASES]
    return "\n".join([
        "# Bad input: what each command refuses, and the message it prints",
        "",
        "Each row is a test (`tests/test_bad_input.py`, generated by `python -m tests.test_bad_input`).",
        "Every command checks its options and inputs before any heavy work and prints one line,",
        "`<command>: error: <message>`, exits with code 2 and writes nothing. `{tmp}`, `{m_ckpt}`, ... stand",
        "for files the test makes; `{crafted}` is a checkpoint whose unpickling would run a shell command.",
        f"The train and evaluate rows are composed with `experiment=smoke`. {len(CASES)} cases.",
        "",
        "| command | input | arguments | message (a part of it) |",
        "|---|---|---|---|",
        *rows,
        "",
        "## Recordings that are read, with a warning",
        "",
        "`violin-generate` and `violin-transcribe` pass a recording through",
        "`violin_lightning.data.features.check_recording` before T or M hears it. Below 16 kHz it is refused (the",
        "row above); inside the ranges the randomised renderings cover (`data/randomise.py`) it is left as it is;",
        "outside them it is brought back, and each change is one warning line",
        "(`test_recordings_outside_the_trained_ranges_are_fixed_or_reported_with_a_warning`); what the",
        "transcription and a guide MIDI are checked against comes after:",
        "",
        "| the recording | what is done |",
        "|---|---|",
        "| a stereo pair in anti-phase (the mono mix under a tenth of the channels' RMS) | its louder "
        "channel is read alone |",
        "| a DC offset beyond ±0.04 (twice the randomiser's) | removed |",
        "| a peak above full scale (a float file), or under -42 dBFS (6 dB under the quietest rendering) | scaled "
        "to a peak of -6 dBFS |",
        "| clipping: runs of 3 or more samples flat at a full-scale peak, on more than 0.1 % of the samples | "
        "reported (it cannot be undone) |",
        "| T's or the tracker's reading: no note from audio that sounds, or over 3 times (under a third) the audio's "
        "onsets, with 10 notes of slack | named (`test_a_reading_that_does_not_match_the_audio_is_named`) |",
        "| a guide MIDI of which under 90 % of the notes can be played over the audio | named, with the count "
        "(`test_a_guide_midi_that_does_not_fit_the_audio_is_a_warning`) |",
        "| a guide MIDI whose onsets correlate under 0.3 with the audio's (each a train of 50 ms Gaussians; "
        "librosa's onset detector on the audio): a MIDI of another piece | named, with the notes dropped and the "
        "correlation; the recording's own MIDI is not "
        "(`test_a_guide_midi_of_another_piece_is_named_with_the_onset_correlation`) |",
        "",
        "## Recordings that `violin-import` reads with a warning, or refuses",
        "",
        "The importer's checks of what a marker file says about itself (`docs/importer.md`); each is a test in",
        "`tests/test_import.py`:",
        "",
        "| the recording | what is done |",
        "|---|---|",
        "| a TRC or C3D that holds fewer frames than its header declares (cut at a row, or to 85 % of its bytes) | "
        "read with a warning giving both lengths "
        "(`test_a_marker_file_cut_short_is_read_with_a_warning_that_names_both_lengths`) |",
        "| an instrument marker missing in every frame | the pose fitted on the others, with a warning bounding its "
        "rotation error per mm of noise; refused where they lie on a line (the bow without `BFRG`) "
        "(`test_an_instrument_marker_missing_in_every_frame`) |",
        "| numbers in metres under a header that says millimetres | refused, the message naming `--units m` (the "
        "instruments fit their templates at that factor); `--units` wins over the file's unit "
        "(`test_metres_written_as_millimetres_get_the_units_named_and_units_overrides_the_file`) |",
        "| a file whose performer faces another way than the file axis that becomes our +y (a y-up file turned "
        "about x came in turned 90 degrees) | the heading detected from the pelvis and turned onto +y by a multiple "
        "of 90 degrees, or `--forward` (the map's `forward:`) given; a forward axis along the up axis is refused "
        "(`test_a_y_up_file_turned_about_x_faces_forward_detected_or_given`) |",
        "| a gap fill estimated worse than `--max-fill-error-mm` (10 mm; a cubic across a bow change) | left out, "
        "its take frames masked (widened to `--max-gap-frames` + 1 so that the cache does not interpolate them) "
        "and counted in the report "
        "(`test_a_gap_fill_over_the_fill_error_bound_is_masked_not_passed_off_as_measured`, "
        "`test_fill_error_estimates_bound_the_fills_they_keep`) |",
        "",
    ])  # fmt: skip


def test_docs_table_is_the_matrix():
    assert DOCS.read_text() == render_table(), "run `python -m tests.test_bad_input` to rewrite docs/bad_input.md"


if __name__ == "__main__":
    DOCS.write_text(render_table())
    print(f"wrote {DOCS} ({len(CASES)} cases)")
