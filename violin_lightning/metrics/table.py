"""The results-table writer: every results table of the project is written here.

Layout of the paper's Table 1: one row per method, the ``method`` column first, then the metric
columns; a row named ``"Ground truth"`` (if given) is placed last; a missing value prints as
``–``. Each table states its protocol (``docs/paper.md``, "The table protocol").

Files for ``path = out/table1``:

* ``out/table1.md``: optional ``## title``, the Markdown table, then ``Protocol:`` and one bullet per
  protocol entry, then optional notes (e.g. why a paper number is not comparable);
* ``out/table1.csv``: a plain CSV (no comment lines) with the header ``method,<columns…>``, numbers
  at full precision, an empty field for a missing value;
* ``out/table1.protocol.json``: the protocol as a JSON object (:func:`protocol_path`), so the CSV
  stays readable by any CSV reader. :func:`read_table` reads both back.
"""

from __future__ import annotations

import csv
import json
import math
import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "GROUND_TRUTH",
    "MISSING",
    "PROTOCOL_KEYS",
    "format_table",
    "write_table",
    "read_table",
    "protocol_path",
    "sampler_protocol",
]

GROUND_TRUTH = "Ground truth"
MISSING = "–"
#: What every results table states (``docs/paper.md``): sampler, its steps, the seed(s), the number of
#: test windows, and which A scored the ARD.
PROTOCOL_KEYS: tuple[str, ...] = ("sampler", "steps", "seeds", "n_windows", "ard_model")


def sampler_protocol(sampler: str, steps: int, eta: float, timesteps: int) -> dict[str, Any]:
    """The protocol's ``sampler`` and ``steps`` entries for a table whose motion ``M.sample`` drew with
    ``sampler`` ("ddim": ``steps`` network evaluations at ``eta``; "ddpm": ancestral sampling over M's
    ``timesteps``, respaced to ``steps`` of them when fewer, eta unused):
    ``{"sampler": "DDIM-50 (eta 0.0)", "steps": 50}``, ``{"sampler": "DDPM-1000", "steps": 1000}`` (the
    full chain) or ``{"sampler": "DDPM-250 (respaced from 1000)", "steps": 250}``."""
    name = str(sampler).lower()
    if name == "ddim":
        return {"sampler": f"DDIM-{int(steps)} (eta {float(eta)})", "steps": int(steps)}
    if name == "ddpm":
        spaced = f" (respaced from {int(timesteps)})" if int(steps) != int(timesteps) else ""
        return {"sampler": f"DDPM-{int(steps)}{spaced}", "steps": int(steps)}
    raise ValueError(f"results table: unknown sampler {sampler!r} (ddim or ddpm)")


#: Default number format: 4 significant digits, like the paper's Table 1 (0.0238, 0.000193, 257).
DEFAULT_FORMAT = ".4g"


def _is_missing(v: Any) -> bool:
    return v is None or (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isnan(float(v)))


def _to_python(v: Any) -> Any:
    item = getattr(v, "item", None)  # torch / numpy scalars
    if callable(item) and getattr(v, "ndim", 0) == 0:
        return item()
    return v


def _fmt(v: Any, spec: str) -> str:
    v = _to_python(v)
    if _is_missing(v):
        return MISSING
    if isinstance(v, numbers.Real) and not isinstance(v, bool):
        return format(float(v), spec) if spec else repr(float(v))
    return str(v)


def _ordered(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    for i, r in enumerate(rows):
        if "method" not in r:
            raise ValueError(f"results table: row {i} has no 'method' entry: {dict(r)}")
    return [r for r in rows if r["method"] != GROUND_TRUTH] + [r for r in rows if r["method"] == GROUND_TRUTH]


def _check_protocol(protocol: Mapping[str, Any], required: Sequence[str]) -> None:
    missing = [k for k in required if k not in protocol]
    if missing:
        raise ValueError(
            f"results table: the protocol misses {missing} (every table states {list(required)}; "
            "use a value such as 'n/a' where one does not apply)"
        )


def _protocol_value(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return ", ".join(str(_to_python(x)) for x in v)
    return str(_to_python(v))


def format_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    protocol: Mapping[str, Any] | None = None,
    title: str | None = None,
    float_format: str | Mapping[str, str] | None = None,
    notes: Sequence[str] | None = None,
) -> str:
    """The Markdown text of a results table (see the module docstring).

    ``rows``: dicts with ``"method"`` and any of ``columns`` (missing/None/NaN → ``–``);
    ``float_format``: one format spec for all columns or ``{column: spec}`` (default ``.4g``)."""
    cols = [c for c in columns if c != "method"]
    specs = {
        c: (
            float_format.get(c, DEFAULT_FORMAT)
            if isinstance(float_format, Mapping)
            else float_format or DEFAULT_FORMAT
        )
        for c in cols
    }
    lines: list[str] = []
    if title:
        lines += [f"## {title}", ""]
    lines.append("| " + " | ".join(["method", *cols]) + " |")
    lines.append("|" + "---|" * (len(cols) + 1))
    for r in _ordered(rows):
        cells = [str(r["method"])] + [_fmt(r.get(c), specs[c]) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    if protocol:
        lines += ["", "Protocol:", ""]
        lines += [f"- {k}: {_protocol_value(v)}" for k, v in protocol.items()]
    if notes:
        lines += ["", "Notes:", ""]
        lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def protocol_path(path: str | Path) -> Path:
    """The protocol file beside a table: ``<stem>.protocol.json``."""
    p = Path(path)
    if p.suffix in (".md", ".csv"):
        p = p.with_suffix("")
    return p.parent / f"{p.name}.protocol.json"


def write_table(
    rows: Sequence[Mapping[str, Any]],
    path: str | Path,
    columns: Sequence[str],
    protocol: Mapping[str, Any],
    title: str | None = None,
    float_format: str | Mapping[str, str] | None = None,
    notes: Sequence[str] | None = None,
    required_protocol: Sequence[str] = PROTOCOL_KEYS,
) -> tuple[Path, Path]:
    """Write a results table to ``<path>.md``, ``<path>.csv`` and ``<path>.protocol.json`` (``path``
    is a stem; a ``.md``/``.csv`` suffix is dropped). Returns ``(md_path, csv_path)``.

    ``protocol`` must hold ``required_protocol`` (default :data:`PROTOCOL_KEYS`: sampler, steps,
    seeds, n_windows, ard_model); other entries are written too. Parent folders are created."""
    _check_protocol(protocol, required_protocol)
    stem = Path(path)
    if stem.suffix in (".md", ".csv"):
        stem = stem.with_suffix("")
    stem.parent.mkdir(parents=True, exist_ok=True)
    md_path = stem.parent / f"{stem.name}.md"
    csv_path = stem.parent / f"{stem.name}.csv"
    md_path.write_text(format_table(rows, columns, protocol, title, float_format, notes), encoding="utf-8")
    cols = [c for c in columns if c != "method"]
    with csv_path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["method", *cols])
        for r in _ordered(rows):
            vals = []
            for c in cols:
                v = _to_python(r.get(c))
                vals.append(
                    ""
                    if _is_missing(v)
                    else (
                        repr(float(v)) if isinstance(v, numbers.Real) and not isinstance(v, bool) else str(v)
                    )
                )
            w.writerow([r["method"], *vals])
    protocol_path(stem).write_text(
        json.dumps(
            {
                k: _to_python(v) if not isinstance(v, (list, tuple)) else [_to_python(x) for x in v]
                for k, v in protocol.items()
            },
            indent=2,
            default=str,
        )
        + "\n",
        encoding="utf-8",
    )
    return md_path, csv_path


def read_table(csv_path: str | Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Read a table written by :func:`write_table`: ``(rows, protocol)``; numbers become floats, empty
    fields None; the protocol is ``{}`` if its file is absent."""
    csv_path = Path(csv_path)
    rows: list[dict[str, Any]] = []
    with csv_path.open(newline="", encoding="utf-8") as fh:
        for rec in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in rec.items():
                if k == "method":
                    row[k] = v
                elif v == "":
                    row[k] = None
                else:
                    try:
                        row[k] = float(v)
                    except ValueError:
                        row[k] = v
            rows.append(row)
    pp = protocol_path(csv_path)
    protocol = json.loads(pp.read_text(encoding="utf-8")) if pp.exists() else {}
    return rows, protocol
