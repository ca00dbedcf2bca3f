"""Marker maps: how a recording's labels become our 73 joints and the violin's and bow's poses.

A map is a YAML file (shipped ones live in ``conf/import/``; ``docs/importer.md`` describes the
format and the shipped marker set). Top-level keys:

``units``, ``up``
    Used when a marker file does not declare its units (``mm``, ``cm``, ``m``) or up axis
    (``+z``, ``+y``, ...). ``null`` means "the file must say".
``forward``
    The file axis the performer faces (``+x``, ``-z``, ...), turned onto our +y; ``null`` (the default):
    detected from the pelvis (``recording.face_forward``). ``--forward`` wins over it.
``residual_threshold_mm``
    Rigid fits (violin, bow) whose RMS residual exceeds this are gaps in that frame (default 4).
``frames``
    Named segment frames built from markers, for joints at an offset inside the body::

        thorax:
          origin: [C7, CLAV, T6, STRN]                      # the mean of these markers
          primary: {axis: x, from: [LCLV], to: [RCLV]}      # exactly this direction
          secondary: {axis: z, from: [T6, STRN], to: [C7, CLAV]}  # orthogonalised against primary

    The third axis completes a right-handed frame. Or a rigid cluster, fitted each frame (Kabsch;
    a missing marker is left out while 3 remain)::

        head:
          cluster: {LFHD: [-0.07, 0.085, 0], RFHD: [0.07, 0.085, 0], ...}  # positions in the frame (m)
``joints``
    One entry per joint of ``skeleton.JOINTS`` (all 73), each of one kind:

    * ``{mean: [A, B, ...]}`` — the mean of the named markers (a joint between markers on
      opposite sides of it: epicondyles, malleoli, styloids);
    * ``{offset: [x, y, z], frame: F, from: [A, ...]}`` — the point at ``offset`` (metres, in frame
      ``F``'s axes) from the mean of ``from`` (default: ``F``'s origin): joint centres inside the
      body (hips, shoulders);
    * ``{digit: [M1, M2, M3, M4], at: Mk, depth: d, dorsal: F}`` — the markers on the back of a
      finger or thumb, one per joint: a circle is fitted through them (at least 3) in their plane,
      and the joint lies ``d`` metres from marker ``Mk`` toward the circle's centre (a curled
      digit's joints lie on an arc, its skin markers on a concentric one outside it). ``dorsal``
      names a frame whose +z is the back of the hand: it gives the plane and the palm side of a
      digit held straight (circle radius over :data:`STRAIGHT_RADIUS`);
    * ``{copy: LABEL}`` — a point the file already holds (a joint solved by the recording software).
``sync`` (optional)
    ``{clap: [A, B]}``: two markers (a clapperboard's arms, or the hands) whose meeting is a sync
    event; used when a file has both (see ``align.py``).
``rigid``
    ``violin`` and ``bow``, each with ``template`` (its tracking markers, at least 3, with their
    positions in the object's frame of ``instrument.py`` in metres, or all ``null``) and optionally
    ``landmarks`` (calibration markers with known positions in that frame, present only in a
    static trial). With a static trial the template is calibrated from the landmarks' fit; without
    one the given positions are used (``null`` positions then are an error).
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from violin_lightning import skeleton as sk
from violin_lightning.errors import RecordingError

#: Shipped maps: ``conf/import/<name>.yaml`` (inside the package when it carries its configs, else
#: the repository's).
_PKG_CONF = Path(__file__).resolve().parents[2] / "conf" / "import"
MAP_DIR = _PKG_CONF if _PKG_CONF.is_dir() else Path(__file__).resolve().parents[3] / "conf" / "import"
DEFAULT_MAP = "vl_fullbody_hands"
DEFAULT_RESIDUAL_MM = 4.0
RIGID_OBJECTS = ("violin", "bow")
_AXES = ("x", "y", "z")
#: A digit whose fitted circle is larger than this (m) is treated as straight: its plane comes from
#: the dorsal hint.
STRAIGHT_RADIUS = 1.0


@dataclass(frozen=True)
class FrameSpec:
    name: str
    origin: tuple[str, ...] = ()
    primary: tuple[str, tuple[str, ...], tuple[str, ...]] | None = None  # (axis, from, to)
    secondary: tuple[str, tuple[str, ...], tuple[str, ...]] | None = None
    cluster: tuple[tuple[str, tuple[float, float, float]], ...] | None = None  # (label, position) pairs

    def labels(self) -> list[str]:
        if self.cluster is not None:
            return [lab for lab, _ in self.cluster]
        return _unique([*self.origin, *self.primary[1], *self.primary[2], *self.secondary[1], *self.secondary[2]])


@dataclass(frozen=True)
class JointSpec:
    name: str
    kind: str  # mean | offset | digit | copy
    markers: tuple[str, ...]  # mean: the markers; offset: `from`; digit: the digit's markers; copy: one label
    frame: str | None = None  # offset: the frame; digit: the dorsal frame
    offset: tuple[float, float, float] | None = None
    at: str | None = None  # digit: the marker of this joint
    depth: float = 0.0  # digit


@dataclass
class RigidSpec:
    name: str
    markers: tuple[str, ...] = ()  # the tracking markers, in template order
    template: dict[str, np.ndarray] = field(default_factory=dict)  # empty: calibrate from a static trial
    landmarks: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class MarkerMap:
    path: Path
    name: str
    description: str
    units: str | None
    up: str | None
    residual_threshold_mm: float
    frames: dict[str, FrameSpec]
    joints: dict[str, JointSpec]
    rigid: dict[str, RigidSpec]
    clap: tuple[str, str] | None = None  # sync.clap: two markers that meet at a clap
    forward: str | None = None  # the file axis the performer faces; None: detected

    # --- loading ------------------------------------------------------------------------------

    @classmethod
    def load(cls, name_or_path: os.PathLike | str | None = None) -> MarkerMap:
        """A shipped map by name (``conf/import/<name>.yaml``) or a YAML file; validated."""
        path = resolve_map(name_or_path)
        try:
            raw = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            problem = getattr(e, "problem", None) or str(e)
            raise RecordingError(path, f"marker map does not parse{where}: {problem}") from e
        except OSError as e:
            raise RecordingError(path, f"cannot read the marker map ({e})") from e
        return cls.from_dict(raw, path)

    @classmethod
    def from_dict(cls, raw, path: os.PathLike | str) -> MarkerMap:
        path = Path(path)
        if not isinstance(raw, dict):
            raise RecordingError(path, f"marker map must be a YAML mapping, got {type(raw).__name__}")
        if raw.get("kind") == "bvh":
            raise RecordingError(path,
                                 "this is a BVH map (kind: bvh): give it with --bvh-map, and a marker map with --map")
        known = {"name", "description", "units", "up", "forward", "residual_threshold_mm", "frames", "joints", "rigid",
                 "sync"}  # fmt: skip
        extra = sorted(set(raw) - known)
        if extra:
            raise RecordingError(path,
                                 f"unknown top-level key(s) {', '.join(extra)} (known: {', '.join(sorted(known))})")
        units = raw.get("units")
        up = raw.get("up")
        if units is not None:
            from violin_lightning.data.importers.markers import unit_scale

            unit_scale(units, path, "units in the map")
        if up is not None:
            from violin_lightning.data.importers.markers import parse_axis

            parse_axis(up, path, "up axis in the map")
        forward = raw.get("forward")
        if forward is not None:
            from violin_lightning.data.importers.markers import parse_axis

            i_f, _ = parse_axis(forward, path, "forward axis in the map")
            if up is not None and i_f == parse_axis(up, path)[0]:
                raise RecordingError(path, f"forward axis {forward!r} lies along the up axis {up!r}")
        thr = raw.get("residual_threshold_mm", DEFAULT_RESIDUAL_MM)
        if not isinstance(thr, (int, float)) or isinstance(thr, bool) or not thr > 0:
            raise RecordingError(path, f"residual_threshold_mm must be a positive number of mm, got {thr!r}")
        frames = {n: _frame(path, n, v) for n, v in (raw.get("frames") or {}).items()}
        joints = _joints(path, raw.get("joints"), frames)
        rigid_raw = raw.get("rigid") or {}
        if not isinstance(rigid_raw, dict):
            raise RecordingError(path, "rigid: must be a mapping with 'violin' and 'bow'")
        rigid = {}
        for obj in RIGID_OBJECTS:
            if obj not in rigid_raw:
                raise RecordingError(path, f"rigid: no '{obj}' entry (its markers and template)")
            rigid[obj] = _rigid(path, obj, rigid_raw[obj])
        extra = sorted(set(rigid_raw) - set(RIGID_OBJECTS))
        if extra:
            raise RecordingError(path, f"rigid: unknown object(s) {', '.join(extra)} (known: violin, bow)")
        sync = raw.get("sync") or {}
        if not isinstance(sync, dict) or not set(sync) <= {"clap"}:
            raise RecordingError(path, f"sync: expected {{clap: [MARKER_A, MARKER_B]}}, got {sync!r}")
        clap = _labels(path, "sync.clap", sync["clap"], min_n=2)[:2] if "clap" in sync else None
        if clap is not None and len(set(clap)) != 2:
            raise RecordingError(path, f"sync.clap: expected two different markers, got {list(clap)}")
        return cls(
            path=path, name=str(raw.get("name") or path.stem), description=str(raw.get("description") or ""),
            units=units, up=up, residual_threshold_mm=float(thr), frames=frames, joints=joints, rigid=rigid,
            clap=clap, forward=forward,
        )  # fmt: skip

    # --- what it needs -----------------------------------------------------------------------------

    def joint_labels(self, joint: str) -> list[str]:
        """Every label a joint's value depends on (its markers and those of its frames)."""
        spec = self.joints[joint]
        out = list(spec.markers)
        if spec.kind == "offset":
            out += self.frames[spec.frame].labels()
        elif spec.kind == "digit":
            out += self.frames[spec.frame].labels()
        return _unique(out)

    def labels(self, static: bool = False, rigid_only: bool = False) -> list[str]:
        """Every label the map uses in a take (``static``: the rigid landmarks instead;
        ``rigid_only``: the violin's and bow's markers only)."""
        out: list[str] = []
        if static:
            for r in self.rigid.values():
                out += [*r.markers, *r.landmarks]
            return _unique(out)
        for j in sk.JOINTS if not rigid_only else ():
            out += self.joint_labels(j)
        for r in self.rigid.values():
            out += list(r.markers)
        return _unique(out)

    def check_labels(
        self, labels: list[str], path: os.PathLike | str, static: bool = False, rigid_only: bool = False
    ) -> None:
        """A :class:`RecordingError` naming the marker file, the map and the first label it lacks."""
        have = set(labels)
        need = self.labels(static, rigid_only)
        missing = [lab for lab in need if lab not in have]
        if not missing:
            return
        users = self._users(missing[0])
        hint = difflib.get_close_matches(missing[0], labels, n=1)
        more = (f" ({len(missing) - 1} more missing: "
                f"{', '.join(missing[1:6])}{' ...' if len(missing) > 6 else ''})" if len(missing) > 1 else "")
        raise RecordingError(
            path,
            f"label {missing[0]!r} of marker map {self.path} (used by {users}) is not in the file"
            + (f"; did you mean {hint[0]!r}?" if hint else "")
            + more,
        )

    def _users(self, label: str) -> str:
        users = [j for j in sk.JOINTS if label in self.joint_labels(j)]
        users += [f"the {o} fit" for o, r in self.rigid.items() if label in r.markers or label in r.landmarks]
        return ", ".join(users[:4]) + (" ..." if len(users) > 4 else "") if users else "the map"


def resolve_map(name_or_path: os.PathLike | str | None) -> Path:
    """``None`` -> the default map; a name -> ``conf/import/<name>.yaml``; else the path."""
    if name_or_path is None:
        name_or_path = DEFAULT_MAP
    p = Path(name_or_path)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists() or os.sep in str(name_or_path):
        if not p.is_file():
            raise RecordingError(p, "marker map does not exist")
        return p
    shipped = MAP_DIR / f"{name_or_path}.yaml"
    if not shipped.is_file():
        names = sorted(q.stem for q in MAP_DIR.glob("*.yaml") if not q.stem.startswith("bvh_"))
        raise RecordingError(shipped, f"no shipped marker map {str(name_or_path)!r} (shipped: {', '.join(names)})")
    return shipped


# --- parsing helpers ------------------------------------------------------------------------------


def _unique(seq) -> list:
    seen, out = set(), []
    for s in seq:
        if s not in seen:
            seen.add(s)
            out.append(s)
    return out


def _labels(path: Path, where: str, v, min_n: int = 1) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, (list, tuple)) or len(v) < min_n or not all(isinstance(s, str) and s.strip() for s in v):
        raise RecordingError(path, f"{where}: expected a list of at least {min_n} marker label(s), got {v!r}")
    return tuple(s.strip() for s in v)


def _vec3(path: Path, where: str, v) -> tuple[float, float, float]:
    if (
        not isinstance(v, (list, tuple))
        or len(v) != 3
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v)
    ):
        raise RecordingError(path, f"{where}: expected 3 numbers (metres), got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _axis_spec(path: Path, where: str, v) -> tuple[str, tuple[str, ...], tuple[str, ...]]:
    if not isinstance(v, dict) or set(v) != {"axis", "from", "to"}:
        raise RecordingError(path, f"{where}: expected {{axis: x|y|z, from: [...], to: [...]}}, got {v!r}")
    if v["axis"] not in _AXES:
        raise RecordingError(path, f"{where}.axis: must be x, y or z, got {v['axis']!r}")
    return v["axis"], _labels(path, f"{where}.from", v["from"]), _labels(path, f"{where}.to", v["to"])


def _joints(path: Path, joints_raw, frames: dict) -> dict:
    """The map's ``joints`` rules, one per joint of the skeleton: an unknown joint (with the nearest name) or a
    joint without a rule is a :class:`RecordingError` naming the map."""
    if not isinstance(joints_raw, dict):
        raise RecordingError(path, "marker map has no 'joints' mapping")
    unknown = [j for j in joints_raw if j not in sk.JOINT_INDEX]
    if unknown:
        hint = difflib.get_close_matches(str(unknown[0]), sk.JOINTS, n=1)
        raise RecordingError(
            path, f"joints: unknown joint {unknown[0]!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
        )
    missing = [j for j in sk.JOINTS if j not in joints_raw]
    if missing:
        raise RecordingError(
            path, f"joints: {len(missing)} of the {sk.J} joints have no rule: {', '.join(missing[:12])}"
            + (" ..." if len(missing) > 12 else "")
        )
    return {j: _joint(path, j, joints_raw[j], frames) for j in sk.JOINTS}


def _frame(path: Path, name: str, v) -> FrameSpec:
    where = f"frames.{name}"
    if isinstance(v, dict) and set(v) == {"cluster"}:
        block = v["cluster"]
        if not isinstance(block, dict) or len(block) < 3:
            raise RecordingError(path, f"{where}.cluster: expected at least 3 markers with positions, got {block!r}")
        pts = tuple((str(k), _vec3(path, f"{where}.cluster.{k}", p)) for k, p in block.items())
        X = np.array([p for _, p in pts])
        if np.linalg.matrix_rank(X - X.mean(0), tol=1e-4) < 2:
            raise RecordingError(path, f"{where}.cluster: the markers are collinear; a frame needs 3 not on one line")
        return FrameSpec(name, cluster=pts)
    if not isinstance(v, dict) or set(v) != {"origin", "primary", "secondary"}:
        raise RecordingError(path, f"{where}: expected origin, primary and secondary (or a cluster), got {v!r}")
    p = _axis_spec(path, f"{where}.primary", v["primary"])
    s = _axis_spec(path, f"{where}.secondary", v["secondary"])
    if p[0] == s[0]:
        raise RecordingError(path, f"{where}: primary and secondary are both the {p[0]} axis")
    return FrameSpec(name, _labels(path, f"{where}.origin", v["origin"]), p, s)


_KINDS = ("mean", "offset", "digit", "copy")


def _joint(path: Path, name: str, v, frames: dict[str, FrameSpec]) -> JointSpec:
    where = f"joints.{name}"
    if not isinstance(v, dict):
        raise RecordingError(path, f"{where}: expected a mapping with one of {', '.join(_KINDS)}, got {v!r}")
    kinds = [k for k in _KINDS if k in v]
    if len(kinds) != 1:
        raise RecordingError(path, f"{where}: needs exactly one of {', '.join(_KINDS)} (got {', '.join(v) or 'none'})")
    kind = kinds[0]
    allowed = {"mean": {"mean"}, "copy": {"copy"}, "offset": {"offset", "frame", "from"},
               "digit": {"digit", "at", "depth", "dorsal"}}[kind]  # fmt: skip
    extra = sorted(set(v) - allowed)
    if extra:
        raise RecordingError(path, f"{where}: unknown key(s) {', '.join(extra)} for a {kind} joint")

    def frame_ref(key: str) -> str:
        f = v.get(key)
        if not isinstance(f, str) or f not in frames:
            raise RecordingError(
                path, f"{where}.{key}: {f!r} is not a frame of this map (frames: {', '.join(frames) or 'none'})"
            )
        return f

    if kind == "mean":
        return JointSpec(name, kind, _labels(path, f"{where}.mean", v["mean"]))
    if kind == "copy":
        return JointSpec(name, kind, _labels(path, f"{where}.copy", v["copy"])[:1])
    if kind == "offset":
        frame = frame_ref("frame")
        src = _labels(path, f"{where}.from", v["from"]) if "from" in v else ()  # () : the frame's origin
        return JointSpec(name, kind, src, frame=frame, offset=_vec3(path, f"{where}.offset", v["offset"]))
    markers = _labels(path, f"{where}.digit", v["digit"], min_n=3)
    at = v.get("at")
    if at not in markers:
        raise RecordingError(path, f"{where}.at: must be one of the digit's markers {list(markers)}, got {at!r}")
    depth = v.get("depth")
    if not isinstance(depth, (int, float)) or isinstance(depth, bool) or not 0 <= depth < 0.05:
        raise RecordingError(path, f"{where}.depth: expected metres in [0, 0.05), got {depth!r}")
    return JointSpec(name, kind, markers, frame=frame_ref("dorsal"), at=at, depth=float(depth))


def _rigid(path: Path, obj: str, v) -> RigidSpec:
    where = f"rigid.{obj}"
    if not isinstance(v, dict) or "template" not in v or not set(v) <= {"template", "landmarks"}:
        raise RecordingError(path, f"{where}: expected 'template' (and optionally 'landmarks'), got {v!r}")
    out = RigidSpec(obj)
    for key in ("template", "landmarks"):
        if key not in v:
            continue
        block = v[key]
        if not isinstance(block, dict) or len(block) < 3:
            raise RecordingError(path, f"{where}.{key}: expected at least 3 markers with positions, got {block!r}")
        if key == "template" and all(p is None for p in block.values()):
            out.markers = tuple(str(k) for k in block)  # positions to be calibrated from a static trial
            continue
        pts = {str(k): np.array(_vec3(path, f"{where}.{key}.{k}", p)) for k, p in block.items()}
        X = np.stack(list(pts.values()))
        if np.linalg.matrix_rank(X - X.mean(0), tol=1e-4) < 2:
            raise RecordingError(path, f"{where}.{key}: the markers are collinear; a pose needs 3 not on one line")
        setattr(out, key, pts)
        if key == "template":
            out.markers = tuple(pts)
    if not out.template and not out.landmarks:
        raise RecordingError(path,
                             f"{where}: a template given as nulls needs 'landmarks' to calibrate "
                             f"it from a static trial")
    return out


# --- evaluation -----------------------------------------------------------------------------------


def mean_of(points: dict[str, np.ndarray], labels: tuple[str, ...]) -> np.ndarray:
    """Mean ``[F, 3]`` of the named trajectories; NaN where any is missing."""
    acc = points[labels[0]].copy()
    for lab in labels[1:]:
        acc += points[lab]
    return acc / len(labels)


def frame_rotation(points: dict[str, np.ndarray], spec: FrameSpec) -> tuple[np.ndarray, np.ndarray]:
    """``(R [F,3,3] (columns: the frame's axes in the world), origin [F,3])``; NaN where a marker is
    missing (a cluster frame: where fewer than 3 of its markers are present)."""
    if spec.cluster is not None:
        from violin_lightning import geometry

        X = np.stack([points[lab] for lab, _ in spec.cluster], 1)
        pose, _ = geometry.kabsch(X, np.array([p for _, p in spec.cluster]), min_markers=3)
        return pose[:, :3, :], pose[:, 3, :]
    ax_p, f_p, t_p = spec.primary
    ax_s, f_s, t_s = spec.secondary
    a = mean_of(points, t_p) - mean_of(points, f_p)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = mean_of(points, t_s) - mean_of(points, f_s)
    b = b - (a * b).sum(-1, keepdims=True) * a
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    i, j = _AXES.index(ax_p), _AXES.index(ax_s)
    k = 3 - i - j
    cols: list[np.ndarray | None] = [None, None, None]
    cols[i], cols[j] = a, b
    cols[k] = np.cross(cols[(k + 1) % 3], cols[(k + 2) % 3])
    return np.stack(cols, axis=-1), mean_of(points, spec.origin)


def fit_circles(P: np.ndarray, hint: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Circles through the points ``P [F, K, 3]`` (NaN = missing; at least 3 per frame).

    Returns ``(centre [F, 3], normal [F, 3])``: the plane is the points' best-fit plane (the plane of
    the chord and ``hint [F,3]`` when they are nearly collinear), the circle its algebraic
    (Kåsa) least-squares fit. Frames with fewer than 3 points are NaN. A circle larger than
    :data:`STRAIGHT_RADIUS` gets its centre that far from the points, on its side.
    """
    F, K, _ = P.shape
    ok = ~np.isnan(P).any(-1)  # [F, K]
    w = ok.astype(np.float64)
    n = w.sum(-1)
    Pz = np.where(ok[..., None], P, 0.0)
    c = (Pz * w[..., None]).sum(1) / np.maximum(n, 1)[:, None]
    Q = np.where(ok[..., None], Pz - c[:, None], 0.0)
    # The best-fit plane: eigenvectors of the 3x3 scatter (ascending eigenvalues: normal first).
    w_eig, V = np.linalg.eigh(np.einsum("fki,fkj->fij", Q, Q))
    normal = V[:, :, 0].copy()
    e1 = V[:, :, 2].copy()
    # Nearly collinear points: the plane through the chord and the hint.
    S = np.sqrt(np.maximum(w_eig, 0.0))
    flat = S[:, 1] < 0.03 * np.maximum(S[:, 2], 1e-12)
    if flat.any():
        alt = np.cross(e1[flat], hint[flat])
        normal[flat] = alt / np.linalg.norm(alt, axis=-1, keepdims=True)
    e1 = e1 - (e1 * normal).sum(-1, keepdims=True) * normal
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(normal, e1)
    x = (Q * e1[:, None]).sum(-1)
    y = (Q * e2[:, None]).sum(-1)
    A = np.stack([x, y, np.ones_like(x)], -1) * w[..., None]
    rhs = -(x * x + y * y) * w
    AtA = np.einsum("fki,fkj->fij", A, A) + 1e-12 * np.eye(3)
    Atb = np.einsum("fki,fk->fi", A, rhs)
    good = n >= 3
    sol = np.full((F, 3), np.nan)
    sol[good] = np.linalg.solve(AtA[good], Atb[good][..., None])[..., 0]
    cx, cy = -0.5 * sol[:, 0], -0.5 * sol[:, 1]
    centre2 = np.stack([cx, cy], -1)
    r = np.linalg.norm(centre2, axis=-1)
    far = r > STRAIGHT_RADIUS
    centre2[far] *= (STRAIGHT_RADIUS / r[far])[:, None]
    centre = c + centre2[:, :1] * e1 + centre2[:, 1:] * e2
    centre[~good] = np.nan
    return centre, normal


@dataclass
class Solved:
    """What a map gives for one recording (before the rigid fits)."""

    joints: np.ndarray  # [F, 73, 3], NaN where a needed marker is missing
    digit_radius: dict[str, np.ndarray] = field(default_factory=dict)


def solve_joints(mm: MarkerMap, points: dict[str, np.ndarray], n_frames: int) -> np.ndarray:
    """The 73 joints ``[F, 73, 3]`` from marker trajectories ``{label: [F, 3]}`` (metres)."""
    out = np.full((n_frames, sk.J, 3), np.nan)
    frames: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def frame(name: str):
        if name not in frames:
            frames[name] = frame_rotation(points, mm.frames[name])
        return frames[name]

    digits: dict[tuple, np.ndarray] = {}
    for j in sk.JOINTS:
        spec = mm.joints[j]
        i = sk.JOINT_INDEX[j]
        if spec.kind in ("mean", "copy"):
            out[:, i] = mean_of(points, spec.markers)
        elif spec.kind == "offset":
            R, origin = frame(spec.frame)
            base = mean_of(points, spec.markers) if spec.markers else origin
            out[:, i] = base + R @ np.asarray(spec.offset)
        else:
            key = (spec.markers, spec.frame)
            P = np.stack([points[m] for m in spec.markers], 1)
            R, _ = frame(spec.frame)
            dorsal = R[..., 2]
            if key not in digits:
                dorsal_ok = np.where(np.isnan(dorsal), np.array([0.0, 0.0, 1.0]), dorsal)
                digits[key] = fit_circles(P, dorsal_ok)[0]
            C = digits[key]
            m = P[:, spec.markers.index(spec.at)]
            u = m - C
            u /= np.linalg.norm(u, axis=-1, keepdims=True)
            # A curled digit's joints lie inside the arc of its markers (toward the centre). A digit
            # held straight has no centre: its palm side is away from the dorsal hint.
            side = np.ones(len(C))
            straight = np.linalg.norm(_nanmean_points(P) - C, axis=-1) >= 0.999 * STRAIGHT_RADIUS
            if straight.any():
                s = np.sign(((_nanmean_points(P) - C)[straight] * dorsal[straight]).sum(-1))
                side[straight] = np.where((s == 0) | np.isnan(s), 1.0, s)
            out[:, i] = m - spec.depth * side[:, None] * u
    return out


def _nanmean_points(P: np.ndarray) -> np.ndarray:
    """Mean ``[F, 3]`` over the present points of ``P [F, K, 3]`` (NaN where none is)."""
    ok = ~np.isnan(P).any(-1)
    n = ok.sum(-1)
    s = np.where(ok[..., None], P, 0.0).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return s / n[:, None]
