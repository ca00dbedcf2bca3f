"""The rows of a results table: which M checkpoint each row samples and which guide it follows.

A row is ``{"ckpt": path, "guide": {source, mode, rows, weight} or None}`` (``ckpt: mean`` with a guide in
``snap`` mode is the mean pose snapped onto the guide); ``violin-evaluate ckpt=...`` takes a path, a
mapping or a YAML/JSON file of them (:func:`resolve_arms`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from violin_lightning.errors import InputError


def resolve_arms(ckpt) -> dict[str, dict]:
    """``ckpt`` as ``{row name: {"ckpt": path, "guide": {...} or None}}``: a checkpoint path (one row, "M"), a
    mapping, or a ``.yaml``/``.json`` file holding that mapping (names may hold any characters there). A
    mapping's value is a checkpoint path, or ``{ckpt: path, guide: {source, mode, rows}, skeleton: ..., smooth: ...}``
    for a guided row (:mod:`violin_lightning.models.guidance`; ``skeleton``: raw, rigid or planted,
    :mod:`violin_lightning.models.rigid`, default ``violin-evaluate``'s ``skeleton``; ``smooth``: the post-filter's
    sigma in frames, :mod:`violin_lightning.models.smoothing`, default ``violin-evaluate``'s); ``ckpt: mean`` with a
    guide in ``snap`` mode is the mean pose snapped onto the guide."""
    if isinstance(ckpt, DictConfig):
        ckpt = OmegaConf.to_container(ckpt, resolve=True)
    if not isinstance(ckpt, Mapping):
        path = Path(str(ckpt))
        if path.suffix not in (".yaml", ".yml", ".json"):
            return {"M": {"ckpt": str(path), "guide": None, "skeleton": None, "smooth": None}}
        if not path.is_file():
            raise InputError(f"{path}: the list of checkpoints to evaluate does not exist")
        ckpt = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
        if not isinstance(ckpt, dict) or not ckpt:
            raise InputError(f"{path}: expected a mapping {{row name: checkpoint path}}")
    arms = {}
    for k, v in ckpt.items():
        spec = ({"ckpt": str(v), "guide": None, "skeleton": None, "smooth": None} if not isinstance(v, Mapping)
                else {"ckpt": str(v.get("ckpt")), "guide": v.get("guide"), "skeleton": v.get("skeleton"),
                      "smooth": v.get("smooth")})  # fmt: skip
        if spec["guide"] is not None and not isinstance(spec["guide"], Mapping):
            raise InputError(f"ckpt: row {k!r}: guide must be a mapping {{source, mode, rows}}, got {spec['guide']!r}")
        arms[str(k)] = spec
    return arms


def guidance_for(spec: dict | None, fps: float, pitch_min: int, t=None, context: str = "take", dm=None):
    """The :class:`~violin_lightning.models.guidance.Guidance` of a row's ``guide`` settings (None: unguided);
    ``context="take"``: each window's guide is its slice of the whole take's (as in long-form generation),
    ``"window"``: each window is transcribed and planned alone."""
    if not spec:
        return None
    from violin_lightning.models.guidance import Guidance

    takes = dm.full_take if context == "take" else None
    try:
        return Guidance(source=spec.get("source", "t"), mode=spec.get("mode", "constrain"),
                        rows=spec.get("rows", "hands"),
                        fps=fps, pitch_min=pitch_min, transcriber=t, takes=takes, window=int(dm.window),
                        weight=float(spec.get("weight", 1.0)))  # fmt: skip
    except ValueError as err:
        raise InputError(f"guide: {err}") from None
