"""Portable pins: recorded fingerprints of float arrays, compared at a tolerance derived from float32's precision.

A hash of float bytes pins one machine's rounding: another CPU's SIMD kernels, another BLAS, or another
minor version of NumPy, SciPy or librosa moves the last bit of a few values and the hash with it. A pin here
hashes only integers (shapes, counts, the positions of NaNs, integer arrays); a float array is pinned by its
*fingerprint*, a handful of float64 sums over it:

* ``sum`` (Σx), ``abs`` (Σ|x|), ``sq`` (Σx²);
* ``proj``: four projections Σ wᵢx on fixed weights in [-1, 1], made from the element index by integer
  arithmetic alone (a multiplicative hash), so they are the same on every machine;
* ``blocks``, ``blocks_abs``, ``blocks_sq``: Σx, Σ|x| and Σx² over 8 contiguous blocks (a change to a part
  of the array moves its block).

**The tolerance.** A value computed through ``depth`` rounding steps of float32 carries an error of at most
``depth · u`` of its magnitude, u = 2⁻²⁴ (float32's unit roundoff). Values that come out of a cancellation
(audio samples, a sum of harmonics near zero) carry it on the array's own scale, not their own, so each
element's bound is ``e_i = depth · u · (|x_i| + s)``, with s the array's root mean square. A linear
statistic Σ cᵢxᵢ with |cᵢ| ≤ 1 then moves by at most Σ eᵢ over the elements it sums, and Σx² by at most
2 Σ |xᵢ| eᵢ (+ Σ eᵢ², negligible). Each pin states its ``depth``: a float64 computation stored as float32
has depth 1–4 (one rounding at the cast, with float64's own error far below it); a float32 pipeline with
FFTs, matrix products and logs (the mel) a few dozen. A change the pin must see, a seed + 1 or one
constant × 1.0001, moves Σx² by 2·10⁻⁴ of itself, far beyond 2·depth·u ≈ 10⁻⁵ at depth 64: each pinned
module has a mutation test that shows it.

**Recording.** ``VIOLIN_RECORD_PINS=1 pytest tests/<module>`` writes the fingerprints the code gives now
into ``tests/pins/<group>.json`` instead of comparing (a change that means to alter the data records anew
and says why in its commit).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

#: float32's unit roundoff.
U = 2.0**-24
#: Number of contiguous blocks in a fingerprint.
N_BLOCKS = 8
#: Multipliers of the projection weights (odd 32-bit constants: Knuth's and three others).
_MULTIPLIERS = (2654435761, 2246822519, 3266489917, 668265263)
PIN_DIR = Path(__file__).parent / "pins"
RECORD = os.environ.get("VIOLIN_RECORD_PINS", "") not in ("", "0")


def _int_sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype="<i8").tobytes()).hexdigest()[:16]


def _weights(n: int) -> np.ndarray:
    """``[4, n]`` weights in [-1, 1) from the element index by integer arithmetic (the same everywhere)."""
    i = np.arange(1, n + 1, dtype=np.uint64)
    out = np.empty((len(_MULTIPLIERS), n))
    for k, m in enumerate(_MULTIPLIERS):
        h = (i * np.uint64(m)) & np.uint64(0xFFFFFFFF)
        out[k] = h.astype(np.float64) / 2.0**31 - 1.0
    return out


def fingerprint(a) -> dict:
    """The fingerprint of one array (see the module docstring); integer and boolean arrays are hashed."""
    a = np.asarray(a)
    head = {"shape": list(a.shape), "dtype": a.dtype.str}
    if a.dtype.kind in "biu":
        return head | {"sha": _int_sha(a.reshape(-1))}
    x = a.astype(np.float64).reshape(-1)
    nan = np.isnan(x)
    x = np.where(nan, 0.0, x)
    n = max(len(x), 1)
    blocks = np.array_split(np.arange(len(x)), N_BLOCKS)
    return head | {
        "nan": int(nan.sum()), "nan_sha": _int_sha(np.flatnonzero(nan)),
        "sum": float(x.sum()), "abs": float(np.abs(x).sum()), "sq": float((x * x).sum()), "n": n,
        "proj": [float(v) for v in _weights(len(x)) @ x],
        "blocks": [float(x[b].sum()) for b in blocks], "blocks_abs": [float(np.abs(x[b]).sum()) for b in blocks],
        "blocks_sq": [float((x[b] * x[b]).sum()) for b in blocks], "blocks_n": [len(b) for b in blocks],
    }  # fmt: skip


def compare(got: dict, want: dict, depth: float) -> list[str]:
    """What differs between two fingerprints beyond the tolerance of ``depth`` float32 rounding steps (see the
    module docstring); an empty list when they agree."""
    bad = [f"{k}: {got.get(k)} != {want.get(k)}" for k in ("shape", "dtype", "sha", "nan", "nan_sha")
           if k in want and got.get(k) != want[k]]  # fmt: skip
    if bad or "sha" in want:
        return bad
    eps = depth * U
    s = np.sqrt(want["sq"] / want["n"])

    def check(name, g, w, tol):
        if not abs(g - w) <= tol:
            bad.append(f"{name}: {g!r} against {w!r} (|diff| {abs(g - w):.3g} > tolerance {tol:.3g})")

    lin = eps * (want["abs"] + want["n"] * s)
    check("sum", got["sum"], want["sum"], lin)
    check("abs", got["abs"], want["abs"], lin)
    check("sq", got["sq"], want["sq"], 2 * eps * (want["sq"] + s * want["abs"]) + want["n"] * (eps * 2 * s) ** 2)
    for k, (g, w) in enumerate(zip(got["proj"], want["proj"])):
        check(f"proj[{k}]", g, w, lin)
    for b in range(len(want["blocks"])):
        nb, ab, qb = want["blocks_n"][b], want["blocks_abs"][b], want["blocks_sq"][b]
        tol = eps * (ab + nb * s)
        check(f"blocks[{b}]", got["blocks"][b], want["blocks"][b], tol)
        check(f"blocks_abs[{b}]", got["blocks_abs"][b], want["blocks_abs"][b], tol)
        check(f"blocks_sq[{b}]", got["blocks_sq"][b], want["blocks_sq"][b],
              2 * eps * (qb + s * ab) + nb * (eps * 2 * s) ** 2)
    return bad


def _load(group: str) -> dict:
    path = PIN_DIR / f"{group}.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _store(group: str, key: str, value) -> None:
    PIN_DIR.mkdir(exist_ok=True)
    data = _load(group)
    data[key] = value
    (PIN_DIR / f"{group}.json").write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def mismatches(group: str, key: str, arrays: dict, depth: float, record: bool | None = None) -> list[str]:
    """What of ``arrays`` (name -> array or scalar) differs from the pin ``key`` of ``tests/pins/<group>.json``
    at the tolerance of ``depth`` float32 rounding steps: each array by its fingerprint, each Python int, str
    or bool exactly, each float within ``depth · u`` of its magnitude. Under ``VIOLIN_RECORD_PINS=1`` the pin
    is written from ``arrays`` instead and nothing differs (``record=False``: never, as the mutation tests ask)."""
    got = {}
    for name, v in arrays.items():
        if isinstance(v, (bool, int, str)) or v is None:
            got[name] = v
        elif isinstance(v, float):
            got[name] = {"float": v}
        else:
            got[name] = fingerprint(v)
    if RECORD if record is None else record:
        _store(group, key, got)
        return []
    want = _load(group).get(key)
    if want is None:
        return [f"no pin {key!r} in {PIN_DIR / (group + '.json')}; record it with VIOLIN_RECORD_PINS=1"]
    bad = [f"{name}: missing" for name in want if name not in got]
    bad += [f"{name}: not pinned" for name in got if name not in want]
    for name in set(want) & set(got):
        w, g = want[name], got[name]
        if isinstance(w, dict) and "float" in w:
            if not (isinstance(g, dict) and abs(g["float"] - w["float"]) <= depth * U * abs(w["float"])):
                bad.append(f"{name}: {g} against {w} (rel. tolerance {depth * U:.3g})")
        elif isinstance(w, dict):
            bad += [f"{name}.{m}" for m in compare(g, w, depth)] if isinstance(g,
                    dict) else [f"{name}: {g} against an array"]
        elif g != w:
            bad.append(f"{name}: {g!r} != {w!r}")
    return sorted(bad)


def assert_pinned(group: str, key: str, arrays: dict, depth: float) -> None:
    """Assert that ``arrays`` match their pin (:func:`mismatches`), naming every difference."""
    bad = mismatches(group, key, arrays, depth)
    assert not bad, f"{group}/{key} differs from its pin:\n  " + "\n  ".join(bad[:20])
