"""Tables in the docs that are copies of the tables runs wrote: each number lives in the run's table file, and the
docs are regenerated from it (``violin-results``).

A Markdown document marks each such table with the file that holds it, relative to a runs folder, and optionally
the columns it shows (``|``-separated, in the order shown; the ``method`` column always comes first)::

    <!-- table: demo_table.md -->
    | method | L1 | ... |
    |---|---|...|
    | ... |
    <!-- end table -->

    <!-- table: study/levers.md columns="L1|Jerk ×GT|note F1" -->
    ...
    <!-- end table -->

The source is a ``.md`` file written by :func:`~violin_lightning.metrics.table.write_table` (its first table is
taken, cell for cell: the digits are the writer's, not re-rounded here). :func:`fill_tables` replaces what lies
between the two marks with the source's table; text outside the marks is never touched.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass
from pathlib import Path

from violin_lightning.errors import InputError

__all__ = ["END_MARK", "Block", "fill_tables", "find_blocks", "source_table"]

START = re.compile(r"^<!-- table: (?P<src>\S+)(?P<opts>.*?) -->$")
END_MARK = "<!-- end table -->"
OPTIONS = ("columns",)


@dataclass(frozen=True)
class Block:
    """One marked table of a document: its source (relative to the runs folder), the columns it shows (None: all),
    and the line numbers (0-based) of its start and end marks."""

    source: str
    columns: tuple[str, ...] | None
    start: int
    end: int


def _options(text: str, where: str) -> dict[str, str]:
    try:
        words = shlex.split(text)
    except ValueError as e:
        raise InputError(f"{where}: the table mark's options do not parse ({e})") from None
    opts: dict[str, str] = {}
    for w in words:
        key, sep, value = w.partition("=")
        if not sep or key not in OPTIONS:
            raise InputError(f"{where}: unknown table mark option {w!r} (known: {', '.join(OPTIONS)})")
        opts[key] = value
    return opts


def find_blocks(text: str, name: str = "<document>") -> list[Block]:
    """The marked tables of ``text``, in order. A start mark without its end mark, an end mark without a start, or
    a mark inside another is an :class:`InputError` naming ``name`` and the line."""
    blocks: list[Block] = []
    open_at: int | None = None
    src, cols = "", None
    for i, line in enumerate(text.splitlines()):
        stripped = line.strip()
        if stripped.startswith("<!-- table:"):
            where = f"{name}:{i + 1}"
            m = START.match(stripped)
            if m is None:
                raise InputError(f"{where}: a table mark reads '<!-- table: <file> [columns=\"a|b\"] -->'")
            if open_at is not None:
                raise InputError(f"{where}: a table mark inside the table marked at line {open_at + 1}")
            opts = _options(m["opts"], where)
            src = m["src"]
            cols = tuple(c.strip() for c in opts["columns"].split("|")) if "columns" in opts else None
            open_at = i
        elif stripped == END_MARK:
            if open_at is None:
                raise InputError(f"{name}:{i + 1}: '{END_MARK}' without a table mark before it")
            blocks.append(Block(src, cols, open_at, i))
            open_at = None
    if open_at is not None:
        raise InputError(f"{name}:{open_at + 1}: the table marked here has no '{END_MARK}'")
    return blocks


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def source_table(path: Path, columns: tuple[str, ...] | None = None) -> list[str]:
    """The Markdown lines (header, rule, rows) of the first table of ``path``, a file the table writer wrote,
    showing ``columns`` (after ``method``) when given. A missing column is an :class:`InputError` naming the file
    and the columns it has."""
    lines: list[str] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("|"):
            lines.append(line)
        elif lines:
            break
    if len(lines) < 2:
        raise InputError(f"{path}: holds no Markdown table")
    if columns is None:
        return lines
    head = _cells(lines[0])
    missing = [c for c in columns if c not in head]
    if missing:
        raise InputError(f"{path}: has no column {missing} (it has: {', '.join(head[1:])})")
    idx = [0] + [head.index(c) for c in columns]
    out = ["| " + " | ".join(head[j] for j in idx) + " |", "|" + "---|" * len(idx)]
    for line in lines[2:]:
        cells = _cells(line)
        out.append("| " + " | ".join(cells[j] for j in idx) + " |")
    return out


def fill_tables(text: str, runs: Path, name: str = "<document>",
                partial: bool = False) -> tuple[str, list[Path], list[Path]]:  # fmt: skip
    """``text`` with each marked table replaced by its source's table under ``runs``.

    Returns ``(new_text, read, missing)``: the source files read and those absent. An absent source is an
    :class:`InputError` naming every absent file unless ``partial``, which leaves those tables as they are."""
    lines = text.splitlines()
    blocks = find_blocks(text, name)
    read: list[Path] = []
    missing: list[Path] = []
    out: list[str] = []
    pos = 0
    for b in blocks:
        src = runs / b.source
        out += lines[pos : b.start + 1]
        if src.is_file():
            out += source_table(src, b.columns)
            read.append(src)
        else:
            out += lines[b.start + 1 : b.end]
            missing.append(src)
        pos = b.end
    out += lines[pos:]
    if missing and not partial:
        raise InputError(f"{name}: the runs hold no {', '.join(map(str, missing))} (make the runs first, or "
                         "--partial to regenerate only the tables whose runs exist)")  # fmt: skip
    return "\n".join(out) + ("\n" if text.endswith("\n") else ""), read, missing
