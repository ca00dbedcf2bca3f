"""``violin-results``: regenerate the docs' results tables from the runs that wrote them.

Every table of ``docs/results.md`` that a run wrote is marked with the run's table file
(``<!-- table: demo_table.md -->`` ... ``<!-- end table -->``, relative to the runs folder;
:mod:`violin_lightning.metrics.doc_tables`). This command replaces each marked table with that file's table, so a
number lives in the run's table and nowhere else. The prose around the tables is not touched.

    violin-results                         # docs/results.md from runs/ (every marked run must exist)
    violin-results --partial               # only the tables whose runs exist; the others are listed
    violin-results --check                 # exit 1 if a table differs from its run; writes nothing
    violin-results --runs /scratch/runs docs/results.md

``make demo`` writes ``demo_table.md``; ``violin-evaluate experiment=demo protocol=takes`` the whole-take tables;
``make study`` the ``study/`` tables. Exit status: 0, 1 (``--check`` found a difference), 2 (a bad mark, a
missing run or document: one line naming it, nothing written).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from violin_lightning.commands.cli import say_error
from violin_lightning.errors import InputError
from violin_lightning.metrics.doc_tables import fill_tables, find_blocks
from violin_lightning.utils import atomic_write

PROG = "violin-results"


def _write_doc(path: Path, text: str) -> None:
    """Replace ``path`` with ``text`` atomically, keeping its permissions."""
    mode = path.stat().st_mode & 0o777

    def write(tmp: str) -> None:
        Path(tmp).write_text(text, encoding="utf-8")
        os.chmod(tmp, mode)

    atomic_write(path, write)


def _changed_tables(old: str, new: str, name: str) -> list[str]:
    """The sources of the marked tables whose lines differ between ``old`` and ``new``."""
    a, b = old.splitlines(), new.splitlines()
    return [x.source for x, y in zip(find_blocks(old, name), find_blocks(new, name), strict=True)
            if a[x.start + 1 : x.end] != b[y.start + 1 : y.end]]  # fmt: skip


def regenerate(docs: list[Path], runs: Path, check: bool = False, partial: bool = False) -> int:
    """Fill every document's marked tables from ``runs``; every document is read and checked before any is
    written. Returns the exit status (1: ``check`` found a table that differs)."""
    if not runs.is_dir():
        raise InputError(f"--runs {runs}: no such folder (make demo writes runs/)")
    plans: list[tuple[Path, str, str, list[Path], list[Path]]] = []
    for doc in docs:
        if not doc.is_file():
            raise InputError(f"{doc}: no such document")
        old = doc.read_text(encoding="utf-8")
        if not find_blocks(old, str(doc)):
            raise InputError(f"{doc}: marks no table ('<!-- table: <file> -->' ... '<!-- end table -->')")
        new, read, missing = fill_tables(old, runs, str(doc), partial=partial)
        plans.append((doc, old, new, read, missing))
    status = 0
    for doc, old, new, read, missing in plans:
        changed = _changed_tables(old, new, str(doc))
        state = f"{len(changed)} differ from their runs" if check else f"{len(changed)} regenerated"
        print(f"{doc}: {len(read)} tables read from {runs}, {state}"
              + (f"; no run for {len(missing)}: " + ", ".join(str(m) for m in missing) if missing else ""))  # fmt: skip
        for source in changed:
            print(f"  {source}")
        if check:
            status = max(status, int(bool(changed)))
        elif new != old:
            _write_doc(doc, new)
    return status


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("docs", nargs="*", type=Path, default=[Path("docs/results.md")],
                   help="documents whose marked tables to regenerate (default: docs/results.md)")  # fmt: skip
    p.add_argument("--runs", type=Path, default=Path("runs"), help="the runs folder the marks are relative to")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a marked table differs from its run")
    p.add_argument("--partial", action="store_true",
                   help="regenerate only the tables whose runs exist, and list the others (default: all must exist)")
    args = p.parse_args(argv)
    try:
        return regenerate(args.docs, args.runs, check=args.check, partial=args.partial)
    except InputError as e:
        say_error(PROG, e)
        return 2


if __name__ == "__main__":
    sys.exit(main())
