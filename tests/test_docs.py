"""The README quotes one table, the headline, and it must be docs/results.md's Table 1 of the demo to the digits it
shows: each README row is a row of results.md, each number results.md's rounded as the README rounds it."""

from __future__ import annotations

import re
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: README row -> results.md row (the README names the rows for a reader; results.md as the table writer did).
ROWS = {
    "M, the paper's (λ_ARD = 0)": "M (λ_ARD=0)",
    "M, the paper's (λ_ARD = 1)": "M (λ_ARD=1.0)",
    "M + guide (T), the default": "M (λ_ARD=0) + guide (T)",
    "M + guide (T), raw joints": "M (λ_ARD=0) + guide (T), raw joints",
    "M + guide (true MIDI), the upper bound": "M (λ_ARD=0) + guide (true MIDI)",
    "M + snap (T), post hoc": "M (λ_ARD=0) + snap (T)",
    "Mean pose + snap (T), the control": "Mean pose + snap (T)",
    "Mean pose": "Mean pose",
    "Ground truth": "Ground truth",
}
#: README column -> results.md column.
COLUMNS = {"L1 (m)": "L1", "Jerk ×GT": "Jerk ×GT", "note F1": "note F1", "string acc": "string acc",
           "semitone err": "semitone err", "bone std (mm)": "bone std (mm)", "foot p95 (mm/s)": "foot p95 (mm/s)"}


def _rounded(ref: str, like: str) -> Decimal:
    """The printed number ``ref`` rounded half up to as many decimals as ``like`` shows (decimal arithmetic on the
    printed digits, so 10.25 is 10.3 as a reader rounds it)."""
    digits = len(like.split(".")[1]) if "." in like else 0
    return Decimal(ref).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP)


def tables(text: str) -> list[list[list[str]]]:
    """Every Markdown table of ``text`` as rows of cells (header first, the ``|---|`` line left out)."""
    out, cur = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = [re.sub(r"\*\*", "", c).strip() for c in line.strip().strip("|").split("|")]
            if not all(set(c) <= set("-: ") for c in cells):
                cur.append(cells)
        elif cur:
            out.append(cur)
            cur = []
    return out


def as_dict(table: list[list[str]]) -> dict[str, dict[str, str]]:
    head = table[0]
    return {row[0]: dict(zip(head, row, strict=True)) for row in table[1:]}


def headline_and_results() -> tuple[dict, dict]:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("\n## What the demo shows\n", 1)[1].split("\n## ", 1)[0]
    (head,) = [t for t in tables(section)]
    results = (ROOT / "docs" / "results.md").read_text().split("\n## `make demo`", 1)[1].split("\n## ", 1)[0]
    table1 = next(t for t in tables(results) if t[0][0] == "method" and "s/window" in t[0])
    return as_dict(head), as_dict(table1)


def test_the_readme_headline_is_results_md_s_table_1():
    head, res = headline_and_results()
    assert set(head) == set(ROWS), "README rows without a mapping to docs/results.md"
    assert set(next(iter(head.values()))) - {"method"} == set(COLUMNS)
    for row, cells in head.items():
        want = res[ROWS[row]]
        for col, theirs in COLUMNS.items():
            mine, ref = cells[col], want[theirs]
            if mine == "–" or ref == "–":
                assert mine == ref, (row, col, mine, ref)
                continue
            assert Decimal(mine) == _rounded(ref, mine), (row, col, mine, ref)


def test_a_headline_number_that_differs_is_found():
    head, res = headline_and_results()
    res["M (λ_ARD=0) + guide (T)"]["note F1"] = "0.770"
    cell, ref = head["M + guide (T), the default"]["note F1"], res["M (λ_ARD=0) + guide (T)"]["note F1"]
    assert Decimal(cell) != _rounded(ref, cell)
