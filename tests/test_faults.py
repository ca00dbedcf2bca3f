"""The fault table (``docs/faults.md``), one test per row: SIGTERM, SIGKILL, a non-finite loss, a full disk
(ENOSPC), a corrupt checkpoint and a dying rank. Every training run is the real M on the smoke experiment.

The reference for "the resume continues exactly" is an uninterrupted run of the same config: every
tensor of the resumed run's final checkpoint (weights, EMA weights, optimizer state) must equal it
bit for bit.
"""

from __future__ import annotations

import errno
import io
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import lightning as L
import pytest
import torch

from tests.conftest import compose_config
from tests.tiny_models import write_audio
from violin_lightning import checkpoints, faults, validate
from violin_lightning.commands import cli
from violin_lightning.errors import CheckpointError

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
STEPS = 6  # the smoke experiment checkpoints every 2 steps: 2, 4, 6
COMMON = [f"trainer.max_steps={STEPS}", "link_name=null", "callbacks.two_phase.link=null"]


# ------------------------------------------------------------------------------ fault injection


class SignalAt(L.Callback):
    """Send ``signum`` to this process as the training step that starts at ``step`` begins."""

    def __init__(self, step: int, signum: int = int(signal.SIGTERM)) -> None:
        self.step, self.signum = int(step), int(signum)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            os.kill(os.getpid(), self.signum)


class PoisonAt(L.Callback):
    """Make the step that starts at ``step`` see a NaN in one window's motion; record that batch's takes
    and the weights before and after the step."""

    def __init__(self, step: int) -> None:
        self.step = int(step)
        self.takes: list[str] = []
        self.before: dict | None = None
        self.after: dict | None = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            batch["motion"][0] = float("nan")
            names = trainer.datamodule.take_names
            self.takes = [f"{names[int(t)]} (frame {int(s)})" for t, s in zip(batch["take"], batch["start"])]
            self.before = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.before is not None and self.after is None:
            self.after = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}


class RaiseAt(L.Callback):
    """Rank ``rank`` raises as the step that starts at ``step`` begins (a dying rank)."""

    def __init__(self, step: int, rank: int) -> None:
        self.step, self.rank = int(step), int(rank)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step and trainer.global_rank == self.rank:
            raise RuntimeError(f"rank {self.rank} dies at step {self.step}")


def _cfg(root: Path, out: str, *more: str):
    return compose_config("train_m", root, [f"paths.output_dir={root}/{out}", *COMMON, *more])


def _ckpt_dir(root: Path, out: str) -> Path:
    return root / out / "checkpoints"


def assert_same_state(a: Path, b: Path) -> None:
    """Two checkpoints hold the same step, weights, EMA weights and optimizer state, bit for bit."""
    x, y = torch.load(a, weights_only=True), torch.load(b, weights_only=True)
    assert x["global_step"] == y["global_step"] == STEPS
    for key in ("state_dict", "current_model_state"):
        assert x[key].keys() == y[key].keys()
        differ = [k for k in x[key] if not torch.equal(x[key][k], y[key][k])]
        assert differ == [], (key, differ[:5])
    for sx, sy in zip(x["optimizer_states"][0]["state"].values(), y["optimizer_states"][0]["state"].values()):
        for k in sx:
            assert torch.equal(torch.as_tensor(sx[k]), torch.as_tensor(sy[k])), k


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted smoke M run of STEPS steps (its data is shared by every run in this module)."""
    from violin_lightning.commands.train import train

    root = tmp_path_factory.mktemp("faults")
    train(_cfg(root, "full"))
    return root


def _job_exit(cfg, capsys) -> tuple[int, list[str]]:
    from violin_lightning.commands.train import _job

    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        _job(cfg)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return info.value.code, err


def _script(cmd: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "0"}
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT, **kw)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    t0 = time.monotonic()
    while not path.exists():
        assert proc.poll() is None, f"the run ended before {path} appeared: {proc.stderr.read()[-2000:]}"
        assert time.monotonic() - t0 < timeout, f"{path} did not appear in {timeout:.0f} s"
        time.sleep(0.02)


def _train_cmd(root: Path, out: str, *more: str) -> list[str]:
    return [str(BIN / "violin-train-m"), "experiment=smoke", f"paths.root_dir={root}", f"paths.output_dir={root}/{out}",
            f"hydra.run.dir={root}/{out}", *COMMON, "callbacks.progress_bar=null", *more]  # fmt: skip


# ------------------------------------------------------------------------------ SIGTERM


def test_sigterm_writes_last_ckpt_at_the_step_and_the_resume_is_exact(reference, capsys):
    """SIGTERM during step 3 (of 6): the step finishes, last.ckpt holds step 3 (not a periodic
    checkpoint step), the command exits 143 with one line naming it; resuming from it ends bit-identical
    to the uninterrupted run."""
    from violin_lightning.commands.train import train

    root = reference
    code, err = _job_exit(_cfg(root, "term", "+callbacks.kill._target_=tests.test_faults.SignalAt",
                               "+callbacks.kill.step=2"),
                          capsys)  # fmt: skip
    last = _ckpt_dir(root, "term") / "last.ckpt"
    assert code == faults.EXIT_SIGTERM == 143
    assert err[-1] == (f"violin-train-m: error: stopped by SIGTERM after step 3; wrote {last}: "
                       f"resume with ckpt_path={last}")
    assert torch.load(last, weights_only=True)["global_step"] == 3
    assert sorted(p.name for p in _ckpt_dir(root, "term").iterdir()) == ["last.ckpt", "phase1-end.ckpt",
            "step0000002.ckpt"]
    train(_cfg(root, "term", f"ckpt_path={last}"))
    assert_same_state(last, _ckpt_dir(root, "full") / "last.ckpt")


# ------------------------------------------------------------------------------ the last step


@pytest.mark.parametrize("final", [True, False], ids=["final", "without-final"])
def test_last_ckpt_holds_the_last_step_off_the_interval_and_the_run_extends_exactly(reference, final):
    """max_steps = 5 with checkpoints every 2 steps: last.ckpt holds step 5, not the periodic step 4, and
    it keeps the live weights beside the EMA ones, so that extending it to 6 steps ends bit-identical to
    the uninterrupted 6-step run. Without FinalCheckpoint (``callbacks.final=null``) Lightning leaves
    last.ckpt at step 4: the case the callback exists for."""
    from violin_lightning.commands.train import train

    root, out = reference, f"five_{final}"
    train(_cfg(root, out, "trainer.max_steps=5", *([] if final else ["callbacks.final=null"])))
    last = _ckpt_dir(root, out) / "last.ckpt"
    assert torch.load(last, weights_only=True)["global_step"] == (5 if final else 4)
    if final:
        train(_cfg(root, out, f"ckpt_path={last}"))  # COMMON's max_steps: 6
        assert_same_state(last, _ckpt_dir(root, "full") / "last.ckpt")


class SignalInValidation(L.Callback):
    """Send SIGTERM to this process in the validation that follows step ``step``."""

    def __init__(self, step: int) -> None:
        self.step = int(step)

    def on_validation_batch_start(self, trainer, pl_module, batch, batch_idx, dataloader_idx=0):
        if trainer.global_step == self.step and not trainer.sanity_checking:
            os.kill(os.getpid(), signal.SIGTERM)


def test_sigterm_during_validation_stops_at_once_and_loses_nothing_here(reference, capsys):
    """SIGTERM in the validation after step 4: the run stops without finishing it; the newest checkpoint
    is step 4's (validation and checkpoints share their interval), and the resume ends bit-identical."""
    from violin_lightning.commands.train import train

    root = reference
    code, err = _job_exit(_cfg(root, "term_val", "+callbacks.kill._target_=tests.test_faults.SignalInValidation",
                               "+callbacks.kill.step=4"), capsys)  # fmt: skip
    last = _ckpt_dir(root, "term_val") / "last.ckpt"
    assert code == 143
    assert err[-1] == (f"violin-train-m: error: stopped by SIGTERM after step 4, during validation; "
                       f"the newest checkpoint "
                       f"is {last} (nothing is lost): resume with ckpt_path={last}")  # fmt: skip
    assert torch.load(last, weights_only=True)["global_step"] == 4
    train(_cfg(root, "term_val", f"ckpt_path={last}"))
    assert_same_state(last, _ckpt_dir(root, "full") / "last.ckpt")


@pytest.mark.slow
def test_sigterm_from_outside_stops_the_command_and_the_resume_is_exact(reference):
    """The console script, SIGTERM sent from outside once the step-2 checkpoint exists: exit 143, the last
    line names last.ckpt and its step, and the resume from it ends bit-identical to the uninterrupted run."""
    root = reference
    proc = _script(_train_cmd(root, "cli_term"))
    _wait_for(_ckpt_dir(root, "cli_term") / "step0000002.ckpt", proc)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=240)[1]
    last = _ckpt_dir(root, "cli_term") / "last.ckpt"
    assert proc.returncode == 143, err[-2000:]
    step = torch.load(last, weights_only=True)["global_step"]
    assert 2 <= step < STEPS
    line = [ln for ln in err.splitlines() if ln.strip()][-1]
    # The signal lands in a training step, or in the validation that follows step 2's checkpoint.
    assert line in (f"violin-train-m: error: stopped by SIGTERM after step {step}; wrote {last}: resume "
                    f"with ckpt_path={last}",
                    f"violin-train-m: error: stopped by SIGTERM after step {step}, during validation; "
                    f"the newest checkpoint "
                    f"is {last} (nothing is lost): resume with ckpt_path={last}"), line  # fmt: skip
    resumed = _script(_train_cmd(root, "cli_term", f"ckpt_path={last}"))
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read()[-2000:]
    assert_same_state(last, _ckpt_dir(root, "full") / "last.ckpt")


def test_generate_removes_its_partial_folder_on_sigterm(m_ckpt, tmp_path):
    """violin-generate stopped while it samples: exit 143, one error line naming the output folder, and
    neither the folder nor its .partial sibling is left."""
    audio = write_audio(tmp_path / "long.wav", 60.0, stereo=False)
    out = tmp_path / "gen"
    proc = _script([str(BIN / "violin-generate"), f"audio={audio}", f"ckpt={m_ckpt}", f"out={out}", "guide=none",
                    "video=false",
                    "steps=40", f"hydra.run.dir={tmp_path}/run"])  # fmt: skip
    t0 = time.monotonic()
    while not any(p.name.startswith(".gen.partial-") for p in tmp_path.iterdir()):
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        assert time.monotonic() - t0 < 120
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    errors = [ln for ln in err.splitlines() if "error:" in ln]
    assert proc.returncode == 143, err[-2000:]
    assert errors == [f"violin-generate: error: stopped by SIGTERM; {out} was not written (its "
                      f"partial folder was removed)"]
    assert err.strip().splitlines()[-1] == errors[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.wav", "run"]


def test_evaluate_removes_its_partial_tables_on_sigterm(m_ckpt, a_ckpt, smoke_dataset, tmp_path, monkeypatch, capsys):
    """SIGTERM arrives after the first of violin-evaluate's tables is written: exit 143, one line, and
    none of this run's table files is left (a file that was there before stays)."""
    from violin_lightning.commands import evaluate
    from violin_lightning.metrics import table

    real = table.write_table
    calls = []

    def write_then_term(*a, **k):
        calls.append(real(*a, **k))
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)
        return calls[-1]

    monkeypatch.setattr(table, "write_table", write_then_term)
    tables = tmp_path / "tables"
    tables.mkdir()
    (tables / "notes.txt").write_text("kept")
    cfg = compose_config("evaluate", tmp_path,
                         [f"ckpt={m_ckpt}", f"a_ckpt={a_ckpt}", "data.window=24", "data.n_mels=16",
                                                f"paths.data_dir={smoke_dataset}", "n_windows=2", "steps=2",
                                                f"out={tables}/table"])  # fmt: skip
    with pytest.raises(SystemExit) as info:
        evaluate._hydra_main(cfg)
    err = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
    assert info.value.code == 143 and len(calls) == 1
    assert err == [f"violin-evaluate: error: stopped by SIGTERM; no table was kept at {tables}/table (3 "
                   f"partial files removed)"]
    assert sorted(p.name for p in tables.iterdir()) == ["notes.txt"]


# ------------------------------------------------------------------------------ SIGKILL


@pytest.mark.slow
def test_sigkill_loses_only_the_steps_after_last_ckpt_and_the_resume_is_exact(reference):
    """SIGKILL once the step-4 checkpoint exists (possibly while last.ckpt is being replaced): last.ckpt is
    a complete checkpoint of step 2 or 4, and the resume from it ends bit-identical to the uninterrupted run."""
    root = reference
    proc = _script(_train_cmd(root, "kill"), start_new_session=True)
    _wait_for(_ckpt_dir(root, "kill") / "step0000004.ckpt", proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    last = _ckpt_dir(root, "kill") / "last.ckpt"
    assert checkpoints.read_checkpoint(last)["global_step"] in (2, 4)
    resumed = _script(_train_cmd(root, "kill", f"ckpt_path={last}"))
    assert resumed.wait(timeout=300) == 0, resumed.stderr.read()[-2000:]
    assert_same_state(last, _ckpt_dir(root, "full") / "last.ckpt")
    # A write that the kill cut short may have left its temporary file; the resumed run removed it.
    assert not [p.name for p in last.parent.iterdir() if p.name.startswith(".")]


# ------------------------------------------------------------------------------ a non-finite loss


def _own_callbacks(cfg, monkeypatch) -> list:
    """The run's callbacks, made here so that the test can read them after the run."""
    from violin_lightning import utils

    made = utils.instantiate_dict(cfg.callbacks)
    orig = utils.instantiate_dict
    monkeypatch.setattr(utils, "instantiate_dict", lambda node: made if node is cfg.callbacks else orig(node))
    return made


def test_nan_loss_stops_naming_the_step_the_term_and_the_takes(reference, monkeypatch, capsys):
    """A NaN in the batch of step 3: the run stops before the optimizer step with one line naming the
    step, the loss term and the batch's takes; last.ckpt (step 2) is kept, finite, and nothing newer is
    written."""
    root = reference
    cfg = _cfg(root, "nan", "+callbacks.poison._target_=tests.test_faults.PoisonAt", "+callbacks.poison.step=3")
    poison = next(c for c in _own_callbacks(cfg, monkeypatch) if isinstance(c, PoisonAt))
    code, err = _job_exit(cfg, capsys)
    ckdir = _ckpt_dir(root, "nan")
    assert code == faults.EXIT_FAULT and len(poison.takes) == 4
    assert err[-1] == (f"violin-train-m: error: non-finite loss at step 3: loss_pose = nan (term: "
                       f"loss_pose); the batch's "
                       f"takes: {', '.join(poison.takes)}; the run stopped before the optimizer step; "
                       f"the newest checkpoint, "
                       f"of an earlier step, is {ckdir / 'last.ckpt'}; "
                       f"callbacks.nonfinite.action=skip skips such steps "
                       "instead")  # fmt: skip
    last = checkpoints.read_checkpoint(ckdir / "last.ckpt")
    assert last["global_step"] == 2
    assert all(torch.isfinite(v).all() for v in last["current_model_state"].values() if v.is_floating_point())
    assert sorted(p.name for p in ckdir.iterdir()) == ["last.ckpt", "phase1-end.ckpt", "step0000002.ckpt"]


def test_nan_loss_skip_leaves_the_weights_and_goes_on(reference, monkeypatch):
    """action=skip: the poisoned step 3 changes no weight, the run goes on to the last step, and the
    weights train again after it."""
    from violin_lightning.commands.train import train

    root = reference
    cfg = _cfg(root, "skip", "+callbacks.poison._target_=tests.test_faults.PoisonAt", "+callbacks.poison.step=3",
               "callbacks.nonfinite.action=skip")  # fmt: skip
    made = _own_callbacks(cfg, monkeypatch)
    poison = next(c for c in made if isinstance(c, PoisonAt))
    nonfinite = next(c for c in made if isinstance(c, faults.NonFiniteLoss))
    train(cfg)
    assert nonfinite.skipped == [3]
    assert poison.before is not None and poison.after is not None
    weights = [k for k in poison.before if poison.before[k].is_floating_point() and "normalizer" not in k]
    assert len(weights) > 10
    assert [k for k in weights if not torch.equal(poison.before[k], poison.after[k])] == []  # the step changed nothing
    last = checkpoints.read_checkpoint(_ckpt_dir(root, "skip") / "last.ckpt")
    assert last["global_step"] == STEPS
    cur = last["current_model_state"]
    assert all(torch.isfinite(v).all() for v in cur.values() if v.is_floating_point())
    assert any(not torch.equal(cur[k], poison.after[k]) for k in weights)  # later steps trained


# ------------------------------------------------------------------------------ a full disk


def test_enospc_while_writing_last_ckpt_keeps_the_previous_one(reference, monkeypatch, capsys):
    """The write of last.ckpt at step 4 fails half-way with ENOSPC: last.ckpt still holds step 2, no
    temporary file is left, and the run stops with one line naming the file."""
    real = torch.save
    wrote = {}

    def full_disk(obj, f, *a, **k):
        name = Path(getattr(f, "name", str(f))).name
        if isinstance(obj, dict) and obj.get("global_step", 0) >= 4 and name.startswith(".last.ckpt"):
            buf = io.BytesIO()
            real(obj, buf, *a, **k)
            f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
            f.flush()
            wrote[name] = os.path.getsize(f.name)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(obj, f, *a, **k)

    monkeypatch.setattr(torch, "save", full_disk)
    root = reference
    code, err = _job_exit(_cfg(root, "full_disk"), capsys)
    ckdir = _ckpt_dir(root, "full_disk")
    last = ckdir / "last.ckpt"
    assert code == faults.EXIT_FAULT
    assert err[-1] == (f"violin-train-m: error: writing checkpoint {last} failed (No space left on device); "
                       "last.ckpt still holds the previous checkpoint")  # fmt: skip
    assert list(wrote.values())[0] > 1000  # a partial file was written, and then thrown away
    assert checkpoints.read_checkpoint(last)["global_step"] == 2
    assert checkpoints.read_checkpoint(ckdir / "step0000004.ckpt")["global_step"] == 4
    assert sorted(p.name for p in ckdir.iterdir()) == ["last.ckpt", "phase1-end.ckpt", "step0000002.ckpt",
                                                       "step0000004.ckpt"]


# ------------------------------------------------------------------------------ a corrupt checkpoint


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_corrupt_last_ckpt_is_refused_and_the_previous_one_offered(reference, tmp_path, damage, capsys):
    ckdir = tmp_path / "checkpoints"
    shutil.copytree(_ckpt_dir(reference, "full"), ckdir)
    last = ckdir / "last.ckpt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\x00not a checkpoint" * 100)
    newest = ckdir / "step0000006.ckpt"
    os.utime(newest)  # the newest of the others
    args = ["experiment=smoke", f"paths.root_dir={reference}", f"ckpt_path={last}"]
    with pytest.raises(CheckpointError) as info:
        validate.check_train(cli.compose_command_line("train_m", args))
    msg = str(info.value)
    assert msg.startswith(f"ckpt_path {last} could not be read as a PyTorch checkpoint (")
    assert msg.endswith(f"; the newest readable checkpoint beside it is {newest} (step 6): resume "
                        f"with ckpt_path={newest}")
    with pytest.raises(SystemExit) as code:  # the console script's line
        cli.hydra_command("violin-train-m", "train_m", validate.check_train, lambda: None, argv=args)
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code.value.code == 2 and lines == [f"violin-train-m: error: {' '.join(msg.split())}"]
    # The offered checkpoint is one a resume accepts.
    assert checkpoints.read_resume_checkpoint(newest)["global_step"] == 6


def test_a_corrupt_checkpoint_alone_says_there_is_no_other(tmp_path):
    bad = tmp_path / "last.ckpt"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(CheckpointError,
                       match=r"last\.ckpt could not be read .*; no other readable checkpoint is beside it$"):
        checkpoints.read_resume_checkpoint(bad)


# ------------------------------------------------------------------------------ a dying rank


@pytest.mark.slow
def test_a_dying_rank_stops_the_other_within_seconds(reference):
    """Two gloo processes (trainer=ddp on the CPU); rank 1 raises at step 2. Rank 0 fails its next
    collective and the command exits with an error instead of waiting for the process-group timeout."""
    root = reference
    t0 = time.monotonic()
    proc = _script(_train_cmd(root, "ddp", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2",
                              "trainer.precision=32-true", "+callbacks.die._target_=tests.test_faults.RaiseAt",
                              "+callbacks.die.step=2", "+callbacks.die.rank=1"))  # fmt: skip
    err = proc.communicate(timeout=300)[1]
    took = time.monotonic() - t0
    assert proc.returncode not in (0, None), err[-2000:]
    assert "rank 1 dies at step 2" in err
    assert ("violin-train-m: error: rank 0 of 2 stopped: another rank ended or stopped answering during a collective "
            "(Connection closed by peer); that rank's output has the cause") in err, err[-3000:]
    assert took < 240  # the default process-group timeout is 30 minutes
