"""``violin-evaluate measures=field`` end to end on the smoke experiment: the second table has Table 1's rows and
every field column, and its Ground-truth row reads the ground truth's own values (L1 per part 0, PCK 1, bone
error 0, bow-attack F1 1)."""

from __future__ import annotations

import pytest

from tests.conftest import compose_config
from violin_lightning.metrics.table import read_table


@pytest.mark.slow
def test_measures_field_writes_the_second_table(tmp_path):
    from violin_lightning.commands.evaluate import evaluate
    from violin_lightning.commands.train import train
    from violin_lightning.evaluation import FIELD_COLUMNS

    train(compose_config("train_a", tmp_path, [f"paths.output_dir={tmp_path}/run_a"]))
    train(compose_config("train_m", tmp_path, [f"paths.output_dir={tmp_path}/run_m"]))
    out = tmp_path / "eval" / "table"
    cfg = compose_config("evaluate", tmp_path, [f"paths.output_dir={tmp_path}/eval", f"out={out}",
                                                f"ckpt={tmp_path}/run_m/checkpoints/last.ckpt", "n_windows=4",
                                                "measures=field", "seeds=[0,1]"])  # fmt: skip
    res = evaluate(cfg)
    table1, _ = read_table(out.with_suffix(".csv"))
    field, protocol = read_table(out.with_name("table_field.csv"))
    assert [r["method"] for r in field] == [r["method"] for r in table1]
    assert set(FIELD_COLUMNS) - {"method"} <= set(field[0])
    gt = {r["method"]: r for r in field}["Ground truth"]
    assert gt["L1 body"] == 0.0 and gt["PCK@0.1"] == 1.0 and gt["bone err (mm)"] == 0.0
    assert gt["bow-attack F1"] in (1.0, None)
    m = field[0]
    assert m["sample div (m)"] is not None and m["sample div (m)"] > 0  # two seeds of a diffusion model differ
    assert "field_reference" in protocol and res["field_table"].endswith("table_field.md")
