"""Marker trajectories in and out: C3D (through ezc3d) and TRC (text, read with NumPy).

:func:`read_markers` returns a :class:`MarkerData`: labels, points ``[F, M, 3]`` in **metres** in
our world (**z up**; see ``geometry.py``), NaN where a marker is missing, the frame rate and what
the file says about itself (units, up axis, first frame, subject, events, timecode).

**Units and the up axis** come from the file where it says so (C3D ``POINT:UNITS`` and
``POINT:Y_SCREEN``, the axis that points up on the viewer's screen; the TRC header's ``Units``),
otherwise from the caller's defaults (the marker map's ``units:`` and ``up:``, or the command
line). A file that says nothing, read with no default, is a :class:`RecordingError` naming the
file and the missing declaration. The up axis is turned onto +z by a proper rotation. The forward
axis (the file axis the performer faces), where given (``--forward``, the map's ``forward:``), is turned
onto +y with it (:func:`axes_rotation`); without it the next file axis after the up axis becomes our x,
and the importer detects the heading from the pelvis markers (``recording.py``).

**Missing markers.** C3D points with a negative residual (ezc3d gives them as NaN) and TRC fields
that are empty or ``NaN`` are missing. A C3D with no points, a TRC whose header is not one, and a
TRC row with the wrong number of values are errors that name the file (and the line).

The writers (:func:`write_c3d`, :func:`write_trc`) write millimetres, z up, atomically (a temporary
file renamed into place); they serve the synthetic example recordings and the tests.
"""

from __future__ import annotations

import io
import os
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from violin_lightning.errors import RecordingError, RecordingWarning

#: Length units a file or a map may declare, in metres.
UNITS: dict[str, float] = {"mm": 1e-3, "millimeters": 1e-3, "millimetres": 1e-3, "cm": 1e-2, "m": 1.0,
                           "meters": 1.0, "metres": 1.0, "in": 0.0254}  # fmt: skip
MARKER_SUFFIXES = (".c3d", ".trc")


@dataclass
class MarkerData:
    """Marker trajectories of one recording, in metres, z up."""

    path: Path
    labels: list[str]
    points: np.ndarray  # [F, M, 3] float64, metres, world (z up); NaN = missing
    fps: float
    units: str  # the unit the file's numbers were in
    up: str  # the file's up axis, e.g. "+z" or "+y"
    units_from: str = "file"  # "file" or "default" (the map / command line)
    up_from: str = "file"
    forward: str | None = None  # the file axis turned onto our +y (the way the performer faces); None: not set
    forward_from: str = "not set"
    first_frame: int = 0
    subject: str | None = None
    events: list[tuple[str, float]] = field(default_factory=list)  # (label, seconds from the first frame)
    timecode: str | None = None  # "HH:MM:SS:FF" of the first frame, where the file has one
    timecode_rate: float = 30.0  # timecode frames per second
    timecode_subframe: float = 0.0  # fraction of a timecode frame at the first frame

    @property
    def start_timecode_s(self) -> float | None:
        """Seconds since midnight of the first frame, from its timecode (None without one)."""
        if not self.timecode:
            return None
        from violin_lightning.data.importers.align import parse_timecode

        return parse_timecode(self.timecode, self.timecode_rate,
                              self.path) + self.timecode_subframe / self.timecode_rate

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    @property
    def duration(self) -> float:
        return self.n_frames / self.fps

    def index(self, label: str) -> int:
        return self.labels.index(label)

    def get(self, label: str) -> np.ndarray:
        """``[F, 3]`` trajectory of one label."""
        return self.points[:, self.labels.index(label)]


# --- units and axes -------------------------------------------------------------------------------


def unit_scale(unit: str, path: os.PathLike | str, what: str = "units") -> float:
    key = str(unit).strip().lower()
    if key not in UNITS:
        raise RecordingError(path, f"unknown {what} {unit!r} (known: mm, cm, m, in)")
    return UNITS[key]


_AXIS = re.compile(r"^\s*([+-]?)\s*([xyzXYZ])\s*$")


def parse_axis(axis: str, path: os.PathLike | str, what: str = "up axis") -> tuple[int, float]:
    """``"+Z"``, ``"z"``, ``"-y"`` -> ``(index 0..2, sign ±1)``."""
    m = _AXIS.match(str(axis))
    if not m:
        raise RecordingError(path, f"bad {what} {axis!r} (one of x, y, z with an optional sign, e.g. +z or -y)")
    return "xyz".index(m.group(2).lower()), (-1.0 if m.group(1) == "-" else 1.0)


def up_rotation(axis: str, path: os.PathLike | str) -> np.ndarray:
    """The proper rotation ``R [3,3]`` with ``R @ up_file = +z``: rows are our x, y, z in file axes."""
    i, s = parse_axis(axis, path)
    ez = np.zeros(3)
    ez[i] = s
    j = (i + 1) % 3  # the next file axis becomes our x
    ex = np.zeros(3)
    ex[j] = 1.0
    ey = np.cross(ez, ex)
    return np.stack([ex, ey, ez])


def axes_rotation(up: str, forward: str | None, path, what: str = "forward axis") -> np.ndarray:
    """The proper rotation ``R [3, 3]`` from the file's axes to ours (x to the performer's right, y forward,
    z up): ``up`` onto +z and ``forward`` onto +y (``forward`` None: :func:`up_rotation`). A forward axis
    along the up axis is a :class:`RecordingError` naming ``what``."""
    if forward is None:
        return up_rotation(up, path)
    iu, su = parse_axis(up, path)
    i_f, sf = parse_axis(forward, path, what)
    if i_f == iu:
        raise RecordingError(path, f"{what} {forward!r} lies along the up axis {up!r}; it must be horizontal")
    ez = np.zeros(3)
    ez[iu] = su
    ey = np.zeros(3)
    ey[i_f] = sf
    ex = np.cross(ey, ez)
    return np.stack([ex, ey, ez])


def normalise_axis(axis: str, path) -> str:
    """``"Y"`` -> ``"+y"``."""
    i, s = parse_axis(axis, path)
    return ("+" if s > 0 else "-") + "xyz"[i]


def to_world(points: np.ndarray, unit: str, up: str, path, forward: str | None = None) -> np.ndarray:
    """File coordinates ``[..., 3]`` in ``unit`` with ``up`` (and ``forward``) -> metres, z up (float64)."""
    R = axes_rotation(up, forward, path)
    return (np.asarray(points, np.float64) * unit_scale(unit, path)) @ R.T


def from_world(points: np.ndarray, unit: str, up: str, path, forward: str | None = None) -> np.ndarray:
    """Inverse of :func:`to_world`."""
    R = axes_rotation(up, forward, path)
    return (np.asarray(points, np.float64) @ R) / unit_scale(unit, path)


def _resolve(declared: str | None, default: str | None, path, what: str, option: str,
             force: bool = False) -> tuple[str, str]:  # fmt: skip
    """The file's declaration, else ``default``; ``force``: ``default`` wins over the file's."""
    if force and default:
        return default, f"given, over the file's {declared}" if declared and declared != default else "given"
    if declared:
        return declared, "file"
    if default:
        return default, "default"
    raise RecordingError(
        path,
        f"the file does not declare its {what} and none was given: declare it in the marker map "
        f"('{option}:') or on the command line (--{option})",
    )


# --- C3D ------------------------------------------------------------------------------------------


def _param(params: dict, group: str, name: str):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return None


def _first_str(v) -> str | None:
    if v is None:
        return None
    if isinstance(v, (list, tuple)):
        v = v[0] if len(v) else None
    if v is None:
        return None
    v = str(v).strip()
    return v or None


def read_c3d(path: os.PathLike | str, units: str | None = None, up: str | None = None,
             force_units: bool = False, forward: str | None = None) -> MarkerData:  # fmt: skip
    """Read a C3D file's points (see the module doc for units, axes and missing markers); ``force_units``:
    ``units`` over the unit the file declares (a file written in metres that says millimetres); ``forward``:
    the file axis the performer faces, turned onto our +y."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "marker file does not exist")
    try:
        import ezc3d
    except ImportError as e:  # pragma: no cover - a dependency of the [import] extra
        raise RecordingError(path, "reading C3D needs ezc3d (pip install ezc3d)") from e
    try:
        c = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as e:  # ezc3d raises RuntimeError / ValueError / IndexError on bad files
        raise RecordingError(path, f"not a readable C3D file ({type(e).__name__}: {e})") from e
    params = c["parameters"]
    pts = np.asarray(c["data"]["points"])
    labels = _c3d_labels(path, params, pts)
    fps = float(c["header"]["points"]["frame_rate"] or (_param(params, "POINT", "RATE") or [0])[0])
    if not fps > 0:
        raise RecordingError(path, "C3D has no point rate (POINT:RATE)")
    unit, units_from = _resolve(_first_str(_param(params, "POINT", "UNITS")), units, path, "units", "units",
                                force_units)
    up_axis, up_from = _resolve(_first_str(_param(params, "POINT", "Y_SCREEN")), up, path, "up axis", "up")
    declared = _c3d_declared_frames(path)
    if declared is not None and declared > pts.shape[2]:
        _truncated(path, "C3D", declared, pts.shape[2], fps)
    xyz = np.transpose(pts[:3], (2, 1, 0))  # [F, M, 3]
    # A point that is exactly (0, 0, 0) in every coordinate is how some systems write "missing".
    res = c["data"]["meta_points"].get("residuals") if isinstance(c["data"]["meta_points"], dict) else None
    if res is not None and np.size(res):
        bad = np.transpose(np.asarray(res)[0], (1, 0)) < 0
        xyz = np.where(bad[..., None], np.nan, xyz)
    world = to_world(xyz, unit, up_axis, path, forward)
    first = int(c["header"]["points"]["first_frame"])
    events = _c3d_events(params, first, fps)
    timecode = _first_str(_param(params, "TIMECODE", "START"))
    tc_rate = _param(params, "TIMECODE", "RATE")
    tc_sub = _param(params, "TIMECODE", "SUBFRAME")
    subject = _first_str(_param(params, "SUBJECTS", "NAMES"))
    return MarkerData(
        path=path, labels=labels, points=world, fps=fps, units=unit, up=normalise_axis(up_axis, path),
        units_from=units_from, up_from=up_from, first_frame=first, subject=subject, events=events,
        forward=normalise_axis(forward, path) if forward else None, forward_from="given" if forward else "not set",
        timecode=timecode,
        timecode_rate=float(np.ravel(tc_rate)[0]) if tc_rate is not None and np.size(tc_rate) else 30.0,
        timecode_subframe=float(np.ravel(tc_sub)[0]) if tc_sub is not None and np.size(tc_sub) else 0.0,
    )  # fmt: skip


def _c3d_labels(path: Path, params, pts: np.ndarray) -> list[str]:
    """The point labels of a C3D file (``POINT:LABELS`` then ``LABELS2``), one per point of ``pts``; no points,
    too few labels or a repeated label is a :class:`RecordingError` naming the file."""
    labels = list(_param(params, "POINT", "LABELS") or [])
    labels2 = _param(params, "POINT", "LABELS2")
    if labels2:
        labels += list(labels2)
    n_points = pts.shape[1] if pts.ndim == 3 else 0
    if n_points == 0 or pts.shape[2] == 0:
        raise RecordingError(path, "C3D has no points (POINT:USED is 0 or there are no frames)")
    labels = [str(s).strip() for s in labels[:n_points]]
    if len(labels) < n_points:
        raise RecordingError(path, f"C3D has {n_points} points but only {len(labels)} POINT:LABELS")
    dup = sorted({s for s in labels if labels.count(s) > 1})
    if dup:
        raise RecordingError(path, f"C3D repeats point label(s) {', '.join(dup)}")
    return labels


def _c3d_events(params, first: int, fps: float) -> list[tuple[str, float]]:
    """The C3D file's events ``(label, seconds from its first frame)`` (``EVENT:LABELS`` and ``EVENT:TIMES``)."""
    events = []
    ev_labels = _param(params, "EVENT", "LABELS")
    ev_times = _param(params, "EVENT", "TIMES")
    if ev_labels and ev_times is not None:
        t = np.asarray(ev_times, np.float64).reshape(2, -1) if np.size(ev_times) == 2 * len(ev_labels) else None
        if t is not None:
            for k, lab in enumerate(ev_labels):
                events.append((str(lab).strip(), float(60.0 * t[0, k] + t[1, k]) - first / fps))
    return events


def _c3d_declared_frames(path: Path) -> int | None:
    """The frame count a C3D file's own header declares (words 4 and 5: first and last frame), read from
    its bytes: ezc3d reports the frames it could read, so a file cut short looks complete through it.
    None where the header cannot tell (a last frame at the 16-bit limit, an unknown byte order)."""
    try:
        with open(path, "rb") as f:
            head = f.read(512)
            block = head[0]
            f.seek(max(block - 1, 0) * 512)
            param = f.read(4)
    except OSError:
        return None
    if len(head) < 10 or len(param) < 4:
        return None
    order = {84: "<", 85: "<", 86: ">"}.get(param[3])  # Intel, DEC (little-endian integers), MIPS
    if order is None:
        return None
    first, last = struct.unpack(order + "HH", head[6:10])
    if last >= 65535 or last < first:
        return None
    return last - first + 1


def _truncated(path: Path, kind: str, declared: int, found: int, fps: float) -> None:
    warnings.warn(RecordingWarning(
        f"{path}: its {kind} header declares {declared} frames but the file holds {found} "
        f"({found / fps:.2f} of {declared / fps:.2f} s; a truncated file?); importing the frames it holds"),
        stacklevel=3)  # fmt: skip


def write_c3d(
    path: os.PathLike | str,
    labels: list[str],
    points: np.ndarray,
    fps: float,
    subject: str | None = None,
    events: list[tuple[str, float]] | None = None,
    timecode_s: float | None = None,
    timecode_rate: float = 30.0,
) -> Path:
    """Write points ``[F, M, 3]`` (metres, z up; NaN = missing) as a C3D in millimetres, z up;
    ``timecode_s``: the first frame's time of day (s), written as ``TIMECODE:START`` ("HH:MM:SS:FF"
    at ``timecode_rate``), ``TIMECODE:RATE`` and ``TIMECODE:SUBFRAME`` (the fraction of a frame)."""
    import ezc3d

    path = Path(path)
    pts = np.asarray(points, np.float64) * 1000.0
    F, M, _ = pts.shape
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    data = np.ones((4, M, F))
    data[:3] = np.transpose(pts, (2, 1, 0))
    c["data"]["points"] = data
    c.add_parameter("POINT", "UNITS", ["mm"])
    c.add_parameter("POINT", "X_SCREEN", ["+X"])
    c.add_parameter("POINT", "Y_SCREEN", ["+Z"])
    if subject:
        c.add_parameter("SUBJECTS", "NAMES", [subject])
    if events:
        c.add_parameter("EVENT", "USED", [len(events)])
        c.add_parameter("EVENT", "LABELS", [e[0] for e in events])
        c.add_parameter("EVENT", "CONTEXTS", ["General" for _ in events])
        times = np.array([[e[1] // 60.0 for e in events], [e[1] % 60.0 for e in events]])
        c.add_parameter("EVENT", "TIMES", times.tolist())
    if timecode_s is not None:
        from violin_lightning.data.importers.align import format_timecode

        tc, sub = format_timecode(timecode_s, timecode_rate)
        c.add_parameter("TIMECODE", "START", [tc])
        c.add_parameter("TIMECODE", "RATE", [float(timecode_rate)])
        c.add_parameter("TIMECODE", "SUBFRAME", [float(sub)])
    return _atomic(path, lambda tmp: c.write(str(tmp)))


# --- TRC ------------------------------------------------------------------------------------------


def _trc_rows(path: Path, lines: list[str], n_markers: int) -> np.ndarray:
    """The data rows of a TRC file (after its 5 header lines and any blank ones) as ``[F, 2 + 3 n_markers]``
    (Frame#, Time, X/Y/Z of each marker; an empty field is NaN); a ragged row, no row or an unreadable number
    is a :class:`RecordingError` naming the line."""
    start = 5
    while start < len(lines) and not lines[start].strip():
        start += 1
    rows = [ln.rstrip("\r\n") for ln in lines[start:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if not rows:
        raise RecordingError(path, "TRC has no frames")
    want = 2 + 3 * n_markers
    for k, ln in enumerate(rows):
        n = ln.count("\t") + 1
        if n != want and not (n == want + 1 and ln.endswith("\t")):
            raise RecordingError(
                path,
                f"ragged row at line {start + k + 1}: {n} values, expected {want} "
                f"(Frame#, Time and X/Y/Z of {n_markers} markers)",
            )
    body = "\n".join(ln[:-1] if ln.endswith("\t") and ln.count("\t") == want else ln for ln in rows)
    body = re.sub(r"(?<=\t)(?=\t|\n|$)", "nan", body)
    body = re.sub(r"(?m)^(?=\t)", "nan", body)
    try:
        return np.loadtxt(io.StringIO(body), delimiter="\t", dtype=np.float64, ndmin=2)
    except ValueError as e:
        m = re.search(r"row (\d+)", str(e))
        where = f" at line {start + int(m.group(1))}" if m else ""
        raise RecordingError(path, f"unreadable number{where} ({e})") from e


def read_trc(path: os.PathLike | str, units: str | None = None, up: str | None = None,
             force_units: bool = False, forward: str | None = None) -> MarkerData:  # fmt: skip
    """Read a TRC file (OpenSim / Motive text markers; see the module doc; ``force_units`` and ``forward`` as
    for :func:`read_c3d`)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "marker file does not exist")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise RecordingError(path, f"cannot read ({e})") from e
    lines = text.splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise RecordingError(path, "not a TRC file (line 1 must start with 'PathFileType')")
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    head = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    try:
        fps = float(head.get("DataRate") or head.get("CameraRate") or "nan")
        n_markers = int(float(head["NumMarkers"]))
    except (KeyError, ValueError) as e:
        raise RecordingError(path, f"TRC header (line 3) lacks a readable DataRate/NumMarkers ({e})") from e
    if not fps > 0:
        raise RecordingError(path, "TRC header (line 3) has no DataRate")
    names = [s.strip() for s in lines[3].split("\t")]
    if len(names) < 2 or names[0].lower() not in ("frame#", "frame"):
        raise RecordingError(path, "TRC line 4 must start with 'Frame#' and 'Time'")
    labels = [s for s in names[2:] if s]
    if len(labels) != n_markers:
        raise RecordingError(path, f"TRC header says {n_markers} markers but line 4 names {len(labels)}")
    dup = sorted({s for s in labels if labels.count(s) > 1})
    if dup:
        raise RecordingError(path, f"TRC repeats marker label(s) {', '.join(dup)}")
    if n_markers == 0:
        raise RecordingError(path, "TRC has no markers")
    arr = _trc_rows(path, lines, n_markers)
    try:
        declared = int(float(head.get("NumFrames", "nan")))
    except ValueError:
        declared = None
    if declared is not None and declared > len(arr):
        _truncated(path, "TRC", declared, len(arr), fps)
    xyz = arr[:, 2:].reshape(len(arr), n_markers, 3)
    unit, units_from = _resolve(head.get("Units") or None, units, path, "units", "units", force_units)
    up_axis, up_from = _resolve(None, up, path, "up axis", "up")
    first = int(arr[0, 0]) if np.isfinite(arr[0, 0]) else 1
    return MarkerData(
        path=path, labels=labels, points=to_world(xyz, unit, up_axis, path, forward), fps=fps, units=unit,
        up=normalise_axis(up_axis, path), units_from=units_from, up_from=up_from, first_frame=first - 1,
        forward=normalise_axis(forward, path) if forward else None, forward_from="given" if forward else "not set",
    )  # fmt: skip


def write_trc(path: os.PathLike | str, labels: list[str], points: np.ndarray, fps: float, up: str = "+z") -> Path:
    """Write points ``[F, M, 3]`` (metres, z up; NaN = missing, written as empty fields) as a TRC in
    millimetres, with the file's axes turned so that ``up`` is up (TRC does not record it; OpenSim
    expects +y)."""
    path = Path(path)
    pts = from_world(points, "mm", up, path)
    F, M, _ = pts.shape
    out = io.StringIO()
    out.write(f"PathFileType\t4\t(X/Y/Z)\t{path.name}\n")
    out.write("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n")
    out.write(f"{fps:.2f}\t{fps:.2f}\t{F}\t{M}\tmm\t{fps:.2f}\t1\t{F}\n")
    out.write("Frame#\tTime\t" + "\t".join(f"{lab}\t\t" for lab in labels).rstrip("\t") + "\n")
    out.write("\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(M)) + "\n\n")
    table = np.empty((F, 2 + 3 * M))
    table[:, 0] = np.arange(1, F + 1)
    table[:, 1] = np.arange(F) / fps
    table[:, 2:] = pts.reshape(F, -1)
    buf = io.StringIO()
    np.savetxt(buf, table, fmt=["%d", "%.5f"] + ["%.4f"] * (3 * M), delimiter="\t")
    out.write(buf.getvalue().replace("nan", ""))
    text = out.getvalue()
    return _atomic(path, lambda tmp: Path(tmp).write_text(text))


# --- either ---------------------------------------------------------------------------------------


def read_markers(path: os.PathLike | str, units: str | None = None, up: str | None = None,
                 force_units: bool = False, forward: str | None = None) -> MarkerData:  # fmt: skip
    """:func:`read_c3d` or :func:`read_trc` by the file's suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".c3d":
        return read_c3d(path, units, up, force_units, forward)
    if suffix == ".trc":
        return read_trc(path, units, up, force_units, forward)
    raise RecordingError(path, f"unknown marker file type {suffix!r} (known: .c3d, .trc)")


def _atomic(path: Path, write) -> Path:
    from violin_lightning.utils import atomic_write

    # The temporary name keeps the suffix: ezc3d appends ".c3d" to a name without it.
    return atomic_write(path, write, keep_suffix=True)
