"""The docs' results tables are regenerated from the runs' table files (``violin-results``,
``metrics/doc_tables.py``): a marked table becomes its run's table cell for cell, the prose is untouched, and a bad
mark or a missing run is one line naming the file, with nothing written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from violin_lightning.commands.results import main as results_main
from violin_lightning.errors import InputError
from violin_lightning.metrics.doc_tables import fill_tables, find_blocks, source_table
from violin_lightning.metrics.table import write_table

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = {"sampler": "ddim", "steps": 50, "seeds": [0], "n_windows": 126, "ard_model": "A"}
ROWS = [
    {"method": "Ground truth", "L1": None, "note F1": 0.769, "Jerk": 0.001252},
    {"method": "M (λ_ARD=0)", "L1": 0.030312, "note F1": 0.0781, "Jerk": 0.0128311},
    {"method": "M (λ_ARD=0) + guide (T)", "L1": 0.025704, "note F1": 0.76949, "Jerk": 0.0029054},
]
COLUMNS = ["method", "L1", "note F1", "Jerk"]
FORMAT = {"L1": ".4f", "note F1": ".3f", "Jerk": ".6f"}


def _runs(tmp_path: Path) -> Path:
    runs = tmp_path / "runs"
    write_table(ROWS, runs / "demo_table", COLUMNS, PROTOCOL, title="Table 1", float_format=FORMAT)
    write_table(ROWS[:2], runs / "study" / "levers", COLUMNS, PROTOCOL, float_format=FORMAT)
    return runs


DOC = """# Results

Prose before, with 0.5 in it.

<!-- table: demo_table.md -->
| method | L1 |
|---|---|
| stale | 9.9999 |
<!-- end table -->

- a finding between the tables.

<!-- table: study/levers.md columns="note F1|L1" -->
<!-- end table -->

Prose after.
"""


def _rows(lines: list[str]) -> dict[str, list[str]]:
    return {c[0]: c[1:] for c in ([x.strip() for x in ln.strip("|").split("|")] for ln in lines[2:])}


def test_a_marked_table_becomes_its_runs_table_and_the_prose_stays(tmp_path):
    runs = _runs(tmp_path)
    new, read, missing = fill_tables(DOC, runs)
    assert (read, missing) == ([runs / "demo_table.md", runs / "study" / "levers.md"], [])
    # Outside the marks, not one character changes.
    outside = [re.sub(r"<!-- table:.*?-->\n.*?<!-- end table -->", "", t, flags=re.S) for t in (DOC, new)]
    assert outside[0] == outside[1]
    lines = new.splitlines()
    first, second = find_blocks(new)
    shown = lines[first.start + 1 : first.end]
    md = (runs / "demo_table.md").read_text().splitlines()
    assert shown == [ln for ln in md if ln.startswith("|")]  # cell for cell, the writer's digits
    # The numbers are the rows' own, rounded as the writer's formats say (an independent reading of the cells).
    got = _rows(shown)
    for row in ROWS:
        cells = dict(zip(COLUMNS[1:], got[row["method"]], strict=True))
        for col, value in row.items():
            if col == "method":
                continue
            if value is None:
                assert cells[col] == "–"
            else:
                decimals = int(FORMAT[col][1:-1])
                assert float(cells[col]) == pytest.approx(value, abs=0.5 * 10**-decimals + 1e-12)
    assert got["Ground truth"] == list(got.values())[-1]  # the writer puts the ground truth last
    # The projected table: method first, then the columns in the mark's order.
    proj = lines[second.start + 1 : second.end]
    assert proj[0] == "| method | note F1 | L1 |"
    assert _rows(proj) == {"M (λ_ARD=0)": ["0.078", "0.0303"], "Ground truth": ["0.769", "–"]}
    # Filling again changes nothing.
    assert fill_tables(new, runs)[0] == new


def test_a_missing_run_names_the_file_unless_partial(tmp_path):
    runs = _runs(tmp_path)
    (runs / "study" / "levers.md").unlink()
    with pytest.raises(InputError, match=r"the runs hold no .*study/levers\.md .*--partial"):
        fill_tables(DOC, runs, "results.md")
    new, read, missing = fill_tables(DOC, runs, partial=True)
    assert missing == [runs / "study" / "levers.md"] and read == [runs / "demo_table.md"]
    b = find_blocks(new)[1]
    assert new.splitlines()[b.start + 1 : b.end] == []  # left as it was


@pytest.mark.parametrize(("doc", "message"), [
    ("<!-- table: a.md -->\n| x |\n", r"doc\.md:1: the table marked here has no '<!-- end table -->'"),
    ("text\n<!-- end table -->\n", r"doc\.md:2: '<!-- end table -->' without a table mark"),
    ("<!-- table: a.md -->\n<!-- table: b.md -->\n<!-- end table -->\n", r"doc\.md:2: a table mark inside"),
    ("<!-- table: a.md rows=2 -->\n<!-- end table -->\n", r"doc\.md:1: unknown table mark option 'rows=2'"),
    ("<!-- table: -->\n<!-- end table -->\n", r"doc\.md:1: a table mark reads"),
    ('<!-- table: a.md columns="L1 -->\n<!-- end table -->\n', r"doc\.md:1: the table mark's options do not parse"),
])  # fmt: skip
def test_a_bad_mark_is_one_error_naming_the_line(doc, message):
    with pytest.raises(InputError, match=message):
        find_blocks(doc, "doc.md")


def test_a_column_the_run_lacks_names_the_file_and_its_columns(tmp_path):
    runs = _runs(tmp_path)
    with pytest.raises(InputError, match=r"demo_table\.md: has no column \['DTW'\] \(it has: L1, note F1, Jerk\)"):
        source_table(runs / "demo_table.md", ("DTW",))


def test_the_command_regenerates_checks_and_writes_nothing_on_an_error(tmp_path, capsys):
    runs = _runs(tmp_path)
    doc = tmp_path / "results.md"
    doc.write_text(DOC)
    assert results_main(["--runs", str(runs), "--check", str(doc)]) == 1
    assert doc.read_text() == DOC  # --check writes nothing
    assert "2 differ from their runs" in capsys.readouterr().out
    assert results_main(["--runs", str(runs), str(doc)]) == 0
    filled = doc.read_text()
    assert filled == fill_tables(DOC, runs)[0] and filled != DOC
    assert results_main(["--runs", str(runs), "--check", str(doc)]) == 0
    assert "0 differ from their runs" in capsys.readouterr().out
    # A missing run: exit 2, one line naming it, the document as it was, no temporary file beside it.
    doc.write_text(DOC)
    (runs / "demo_table.md").unlink()
    assert results_main(["--runs", str(runs), str(doc)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("violin-results: error: ") and "demo_table.md" in err and len(err.splitlines()) == 1
    assert doc.read_text() == DOC and sorted(p.name for p in tmp_path.iterdir()) == ["results.md", "runs"]
    assert results_main(["--runs", str(tmp_path / "nope"), str(doc)]) == 2
    assert "--runs" in capsys.readouterr().err
    assert results_main(["--runs", str(runs), str(tmp_path / "absent.md")]) == 2
    assert "absent.md: no such document" in capsys.readouterr().err


def test_every_table_mark_in_results_md_names_a_file_a_command_writes():
    """Each source of docs/results.md's marks is named in the package that writes it (a mistyped source fails)."""
    text = (ROOT / "docs" / "results.md").read_text()
    blocks = find_blocks(text, "docs/results.md")
    assert len(blocks) >= 4
    code = "\n".join(p.read_text() for p in (ROOT / "violin_lightning").rglob("*.py"))
    lines = text.splitlines()
    for b in blocks:
        stem = Path(b.source).stem
        assert b.source.endswith(".md") and re.search(rf"[\"'/]{re.escape(stem)}[\"'.]", code), b.source
        shown = lines[b.start + 1 : b.end]
        assert shown and shown[0].startswith("| method |"), f"the table marked {b.source} is empty"
        if b.columns:
            assert shown[0] == "| " + " | ".join(["method", *b.columns]) + " |"
