"""``docs/your_own_data.md`` walks the synthetic example recording from ``violin-synth --markers``
to training; this test runs the same commands, in order, in an empty folder: the example is
imported, and ``data=takes`` trains A and M on the imported takes (the smoke sizes)."""

from __future__ import annotations

import math
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import compose_config
from violin_lightning.data.take import Take, find_takes

pytest.importorskip("ezc3d")

GUIDE = Path(__file__).resolve().parent.parent / "docs" / "your_own_data.md"


def guide_commands() -> list[list[str]]:
    text = GUIDE.read_text()
    m = re.search(r"<!-- guide-commands.*?-->\s*```bash\n(.*?)```\s*<!-- /guide-commands -->", text, re.S)
    assert m, f"{GUIDE}: no guide-commands block"
    return [shlex.split(line) for line in m.group(1).splitlines() if line.strip() and not line.startswith("#")]


def test_the_guide_block_is_what_this_test_runs():
    cmds = guide_commands()
    assert [c[0] for c in cmds] == ["violin-synth", "violin-import", "violin-train-a", "violin-train-m"]


def test_guide_example_end_to_end(tmp_path, monkeypatch):
    from violin_lightning.commands.import_recordings import main as violin_import
    from violin_lightning.commands.synth import main as violin_synth
    from violin_lightning.commands.train import train

    monkeypatch.chdir(tmp_path)
    out = {}
    for cmd in guide_commands():
        name, args = cmd[0], cmd[1:]
        if name == "violin-synth":
            assert violin_synth(args) == 0
        elif name == "violin-import":
            assert violin_import([*args, "-q"]) == 0
        else:  # the Hydra entry points: the same overrides, composed in-process under tmp_path
            task = "train_a" if name == "violin-train-a" else "train_m"
            overrides = [a for a in args if a != "experiment=smoke"]  # compose_config adds it
            cfg = compose_config(task, tmp_path, [*overrides, f"paths.output_dir={tmp_path}/{task}"])
            out[task] = train(cfg)
    # The example: 8 takes (ground truth) and 8 recordings; 8 imported takes at 30 fps.
    assert len(find_takes(tmp_path / "data/example")) == 8
    assert len(list((tmp_path / "data/example/recordings").glob("*_static.c3d"))) == 8
    takes = find_takes(tmp_path / "data/imported")
    assert len(takes) == 8
    for d in takes:
        t = Take.load(d)
        assert t.fps == 30 and t.source.startswith("import:") and (d / "import_report.txt").is_file()
        assert t.extra["import"]["alignment"]["mocap"]["method"] == "timecode"
    assert any(np.isnan(Take.load(d).joints).any() for d in takes)  # occlusion gaps, masked by the cache
    # data=takes trained A and M on them.
    assert (tmp_path / "runs/a/latest.ckpt").exists() and (tmp_path / "runs/m/latest.ckpt").exists()
    assert math.isfinite(out["train_a"]["train/loss"]) and math.isfinite(out["train_m"]["train/loss"])
    assert len(find_takes(tmp_path / "data/imported")) == 8  # nothing was synthesised into it
