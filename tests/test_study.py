"""``make study``'s orchestration: its Ms trained one after another or several at once, the cores shared
out, existing checkpoints reused, a failed run named by its log; and the seeds' mean and spread."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from violin_lightning.commands import study

# A stand-in for ``violin-train-m``: waits (up to 20 s) until every run of the batch has started, so it
# proves that they ran at once, then writes its checkpoint and the threads it was given.
FAKE = """
import os, sys, time
from pathlib import Path
out, n, fail = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
(out.parent / (out.name + ".started")).write_text("")
t0 = time.time()
while len(list(out.parent.glob("*.started"))) < n and time.time() - t0 < 20:
    time.sleep(0.05)
print("started together" if len(list(out.parent.glob("*.started"))) >= n else "alone")
if fail:
    sys.exit(3)
time.sleep(1.0)  # a failing run ends first
(out / "checkpoints").mkdir(parents=True, exist_ok=True)
import torch
torch.save({"global_step": int(sys.argv[4]), "threads": os.environ.get("OMP_NUM_THREADS", "unset"),
            "args": sys.argv[5:]}, out / "checkpoints" / "last.ckpt")
"""


@pytest.fixture
def fake_train(monkeypatch, tmp_path):
    script = tmp_path / "fake_train.py"
    script.write_text(FAKE)
    failing: set[str] = set()
    expected: dict[str, int] = {"n": 1}

    def job(name, root, overrides, steps, extra):
        return [sys.executable, str(script), str(root / name), str(expected["n"]), "1" if name in failing else "0",
                str(steps), *extra]

    monkeypatch.setattr(study, "_m_job", job)
    return expected, failing


def test_runs_train_at_once_with_the_cores_shared_out(tmp_path, fake_train):
    expected, _ = fake_train
    expected["n"] = 2
    root = tmp_path / "study"
    root.mkdir()
    ckpts = study.train_all([("m_a", 10, []), ("m_b", 20, [])], root, [], n_jobs=2)
    assert ckpts == [root / "m_a/checkpoints/last.ckpt", root / "m_b/checkpoints/last.ckpt"]
    threads = str(max(1, (os.cpu_count() or 1) // 2))
    for name, ckpt in zip(("m_a", "m_b"), ckpts):
        assert torch.load(ckpt)["threads"] == threads
        assert (root / f"{name}.log").read_text().strip() == "started together"


def test_one_at_a_time_finished_checkpoints_reused_and_stopped_ones_resumed(tmp_path, fake_train, capsys):
    root = tmp_path / "study"
    for name, step in (("m_old", 10), ("m_stopped", 4)):
        (root / name / "checkpoints").mkdir(parents=True)
        torch.save({"global_step": step, "old": True}, root / name / "checkpoints/last.ckpt")
    ckpts = study.train_all([("m_old", 10, []), ("m_stopped", 10, []), ("m_new", 10, [])], root, [], n_jobs=1)
    assert torch.load(ckpts[0]) == {"global_step": 10, "old": True}  # finished: not retrained
    resumed = torch.load(ckpts[1])
    assert resumed["global_step"] == 10 and resumed["args"] == [f"ckpt_path={ckpts[1]}"]  # went on from step 4
    assert torch.load(ckpts[2])["threads"] == os.environ.get("OMP_NUM_THREADS",
            "unset")  # one run: the caller's threads
    out = capsys.readouterr().out
    assert "m_old: reusing" in out and "m_stopped: resuming" in out and "at step 4 of 10" in out
    assert not (root / "m_new.log").exists()  # one at a time: its output is the caller's


def test_a_failed_run_names_its_log(tmp_path, fake_train):
    expected, failing = fake_train
    expected["n"] = 2
    failing.add("m_bad")
    root = tmp_path / "study"
    root.mkdir()
    with pytest.raises(RuntimeError, match=r"training m_bad failed \(exit 3\); see .*m_bad\.log"):
        study.train_all([("m_bad", 10, []), ("m_ok", 10, []), ("m_later", 10, [])], root, [], n_jobs=2)
    assert (root / "m_ok/checkpoints/last.ckpt").exists()  # the run beside it finished
    assert not (root / "m_bad/checkpoints").exists()
    assert not (root / "m_later.log").exists()  # queued behind the failure: never started


def test_seed_spread_is_mean_and_population_std(tmp_path):
    from violin_lightning.commands.evaluate import COLUMNS, FLOAT_FORMAT
    from violin_lightning.metrics.table import read_table, write_table

    vals = {0: 0.80, 1: 0.83, 2: 0.77}
    rows = []
    for s, v in vals.items():
        rows.append({"method": f"M seed {s}", "note F1": v / 10, "L1": 0.03 + s * 1e-3})
        rows.append({"method": f"M seed {s} + guide (T)", "note F1": v, "L1": 0.025})
    write_table(rows, tmp_path / "seeds", COLUMNS,
                {"sampler": "ddim", "steps": 50, "seeds": [0], "n_windows": 3, "ard_model": "a"},
                title="seeds", float_format=FLOAT_FORMAT)
    study.write_spread(tmp_path / "seeds.csv", tmp_path / "summary")
    out, protocol = read_table(tmp_path / "summary.csv")
    by = {r["method"]: r for r in out}
    g = np.array(list(vals.values()))
    assert float(by["M + guide (T) (mean over 3 seeds)"]["note F1"]) == pytest.approx(g.mean(), abs=1e-4)
    assert float(by["M + guide (T) (std over 3 seeds)"]["note F1"]) == pytest.approx(g.std(), abs=1e-4)
    assert float(by["M (std over 3 seeds)"]["L1"]) == pytest.approx(np.std([0.030, 0.031, 0.032]), abs=1e-5)
    assert protocol["training seeds"] == [0, 1, 2] and protocol["seeds"] == [0]  # M's seeds; sampling's kept


def test_study_refuses_without_the_demo_models(tmp_path, capsys):
    assert study.main(["--runs-dir", str(tmp_path / "runs"), "--only", "seeds"]) == 2
    assert "a/latest.ckpt does not exist; run `make demo` first" in capsys.readouterr().err
    assert Path(tmp_path / "runs" / "study").is_dir()


def test_scaling_stage_trains_the_multiples_asked_and_scores_each_guided_and_not(tmp_path, fake_train, monkeypatch):
    root = tmp_path / "study"
    root.mkdir()
    scored = {}
    monkeypatch.setattr(study, "score", lambda rows, root_, name, ov: scored.update(rows=rows, name=name))
    study.stage_scaling(root, [], 100, jobs=1, multiples=(3, 1))
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["m_seed0_100", "m_seed0_300"]
    assert scored["name"] == "scaling"
    rows = scored["rows"]
    assert [k for k in rows if "+" not in k] == ["M 100 steps", "M 300 steps"]
    guided = {k: v for k, v in rows.items() if "+" in k}
    assert len(guided) == 2 and all(v["guide"] == study.default_guide() for v in guided.values())
    assert rows["M 300 steps"] == str(root / "m_seed0_300/checkpoints/last.ckpt")


def test_every_stage_s_training_overrides_compose_with_the_real_config(tmp_path, monkeypatch):
    """Each M a stage trains is a ``violin-train-m`` command whose overrides must compose with
    ``conf/`` (the guide options are in ``conf/model/m.yaml``, so they need no ``+``) and reach the model."""
    from tests.conftest import compose_config

    jobs: list[tuple[str, int, list[str]]] = []

    def capture(js, root, overrides, n_jobs=1):
        jobs.extend(js)
        return [root / name / "checkpoints" / "last.ckpt" for name, _, _ in js]

    monkeypatch.setattr(study, "train_all", capture)
    monkeypatch.setattr(study, "score", lambda *a, **k: tmp_path / "t.csv")
    monkeypatch.setattr(study, "write_spread", lambda *a, **k: None)
    root = tmp_path / "study"
    root.mkdir()
    study.stage_seeds(root, [], 100)
    study.stage_scaling(root, [], 100)
    study.stage_levers(root, [], 100, tmp_path)
    names = [n for n, _, _ in jobs]
    assert {"m_cond_100", "m_cond_jitter_100", "m_contact_100", "m_seed2_100", "m_seed0_900"} <= set(names)
    # the levers stage trains every research arm of conf/levers/
    arms = {o.split("=", 1)[1] for _, _, extra in jobs for o in extra if o.startswith("levers=")}
    assert arms == {p.stem for p in (Path(__file__).parents[1] / "conf" / "levers").glob("*.yaml")}
    for name, steps, extra in jobs:
        cmd = study._m_job(name, root, [], steps, extra)
        over = [c for c in cmd[1:] if not c.startswith("hydra.")]
        cfg = compose_config("train_m", tmp_path, over)
        assert cfg.trainer.max_steps == steps and cfg.callbacks.two_phase.switch_step == steps
        for o in extra:
            key, value = o.split("=", 1)
            if key == "levers":  # a research arm's config: every model value it sets reaches the model
                import yaml

                arm = yaml.safe_load((Path(__file__).parents[1] / "conf" / "levers" / f"{value}.yaml").read_text())
                assert arm["model"], (name, o)
                for k, v in arm["model"].items():
                    want = v if not isinstance(v, dict) else {**cfg.model[k], **v}
                    assert cfg.model[k] == want, (name, o, k)
                continue
            node = cfg
            for part in key.split("."):
                node = node[part]
            assert str(node).lower() == value.lower(), (name, o, node)
