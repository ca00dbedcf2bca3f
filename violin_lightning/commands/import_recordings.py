"""``violin-import``: marker recordings (C3D, TRC) and solved skeletons (BVH) -> takes.

See ``docs/your_own_data.md`` for the walk-through and ``docs/importer.md`` for the formats.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from violin_lightning.data.importers.marker_map import MAP_DIR
from violin_lightning.data.importers.markers import MARKER_SUFFIXES
from violin_lightning.data.importers.processing import MAX_FILL_ERROR_MM
from violin_lightning.errors import RecordingError, RecordingWarning

INPUT_SUFFIXES = (*MARKER_SUFFIXES, ".bvh")


def find_recordings(inputs: list[Path]) -> list[Path]:
    """Marker and BVH files named, or found in the folders named (static trials ``*_static.*`` and a
    BVH's instrument markers ``*_instruments.*`` left out)."""
    out: list[Path] = []
    for p in inputs:
        if p.is_dir():
            found = sorted(
                q for q in p.iterdir()
                if q.suffix.lower() in INPUT_SUFFIXES and not q.stem.endswith(("_static", "_instruments"))
                and not q.name.startswith(".")
            )  # fmt: skip
            if not found:
                raise RecordingError(p, f"no recordings in this folder (looked for {', '.join(INPUT_SUFFIXES)})")
            out += found
        elif p.is_file():
            if p.suffix.lower() not in INPUT_SUFFIXES:
                raise RecordingError(p, f"not a recording (known: {', '.join(INPUT_SUFFIXES)})")
            out.append(p)
        else:
            raise RecordingError(p, "does not exist")
    # One recording per name: a .c3d before a .trc before a .bvh of the same stem and folder.
    rank = {".c3d": 0, ".trc": 1, ".bvh": 2}
    best: dict[tuple[Path, str], Path] = {}
    for q in out:
        key = (q.parent, q.stem)
        if key not in best or rank[q.suffix.lower()] < rank[best[key].suffix.lower()]:
            best[key] = q
    skipped = [q for q in out if best[(q.parent, q.stem)] != q]
    for q in skipped:
        print(f"violin-import: note: {q} skipped ({best[(q.parent, q.stem)].name} has its name; "
              "name the file to import it instead)", file=sys.stderr)  # fmt: skip
    chosen = [q for q in out if q not in skipped]
    names = [q.stem for q in chosen]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise RecordingError(inputs[0],
                             f"two recordings in different folders share the name {dup[0]!r}: import them "
                             f"separately with --name")
    return chosen


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="violin-import",
        description="Turn recordings (C3D or TRC markers, or BVH skeletons, with their audio and MIDI) into "
        "takes that data=takes trains on. Each recording's audio, MIDI, sidecar and static trial are "
        "found by its name: <stem>.wav, <stem>.mid, <stem>.json (performer, piece), <stem>_static.c3d.",
        epilog="Example: violin-import data/example/recordings --out data/imported   "
        "(then: violin-train-a data=takes data.data_dir=data/imported)",
    )
    ap.add_argument("recordings", nargs="*", type=Path, help="marker/BVH files, or folders of them")
    ap.add_argument("-o", "--out", type=Path, default=Path("data/imported"),
                    help="folder for the takes (default data/imported)")
    ap.add_argument("--map", default=None,
                    help="marker map: a name in conf/import or a YAML file (default vl_fullbody_hands)")
    ap.add_argument("--list-maps", action="store_true", help="list the shipped maps and exit")
    ap.add_argument("--static", type=Path, default=None, help="static trial to calibrate the violin and bow templates")
    ap.add_argument("--no-static", action="store_true", help="use the map's templates even if <stem>_static.* exists")
    ap.add_argument("--audio", type=Path, default=None, help="audio file (one recording only; default <stem>.wav)")
    ap.add_argument("--midi", type=Path, default=None, help="MIDI file (one recording only; default <stem>.mid)")
    ap.add_argument("--performer", default=None, help="performer name (default: the sidecar's, or the C3D subject)")
    ap.add_argument("--piece", default=None, help="piece name (default: the sidecar's, or the file name)")
    ap.add_argument("--name", default=None, help="take folder name (one recording only; default the file's stem)")
    ap.add_argument("--units", default=None,
                    help="length unit: mm, cm, m (over the file's own declaration, which is read otherwise)")
    ap.add_argument("--up", default=None, help="up axis for files that do not declare one: +z, +y, -y, ...")
    ap.add_argument("--forward", default=None,
                    help="the file axis the performer faces (+x, -z, ...), turned onto +y; default: the map's, "
                         "else detected from the pelvis")  # fmt: skip
    ap.add_argument("--fps", type=int, default=60, help="frame rate of the take (default 60, the data config's)")
    ap.add_argument(
        "--max-gap-frames", type=int, default=12,
        help="marker gaps up to this many take frames are filled (default 12, as data.max_gap_frames); "
             "longer ones are masked",
    )  # fmt: skip
    ap.add_argument("--max-fill-error-mm", type=float, default=MAX_FILL_ERROR_MM,
                    help=f"a gap fill whose estimated error exceeds this is left out and its frames masked "
                         f"(default {MAX_FILL_ERROR_MM:g}; docs/importer.md, step 4)")  # fmt: skip
    ap.add_argument("--lowpass-hz", type=float, default=0.0,
                    help="low-pass the markers at this cut-off (default 0: off)")
    ap.add_argument("--max-residual-mm", type=float, default=None,
                    help="rigid-fit RMS residual over which a frame is a gap (default: the map's)")
    g = ap.add_argument_group("clocks (MIDI and mocap are put on the audio's clock; see docs/importer.md)")
    g.add_argument("--no-align", action="store_true", help="take audio, MIDI and mocap as starting together")
    g.add_argument("--max-offset-s", type=float, default=10.0, help="alignment search range, ± seconds (default 10)")
    g.add_argument("--offset-midi", type=float, default=None, help="audio time (s) of the MIDI's zero: skips its fit")
    g.add_argument("--drift-midi-ppm", type=float, default=None,
                   help="the MIDI clock's drift (ppm; t_audio = offset + (1 + drift) t_midi)")
    g.add_argument("--offset-mocap", type=float, default=None,
                   help="audio time (s) of the mocap's first frame: skips its fit")
    g.add_argument("--drift-mocap-ppm", type=float, default=None, help="the mocap clock's drift (ppm)")
    b = ap.add_argument_group("BVH recordings")
    b.add_argument("--bvh-map", default=None,
                   help="BVH map: a name in conf/import or a YAML file (default bvh_violin_lightning)")
    b.add_argument("--instruments", type=Path, default=None,
                   help="violin and bow markers of a BVH recording (default <stem>_instruments.c3d)")
    ap.add_argument("--overwrite", action="store_true", help="replace takes that exist")
    ap.add_argument("-q", "--quiet", action="store_true", help="print only errors and a summary")
    return ap


def main(argv: list[str] | None = None) -> int:
    from violin_lightning.data.importers.recording import ImportOptions

    ap = build_parser()
    args = ap.parse_args(argv)
    if args.list_maps:
        return _list_maps()
    if not args.recordings:
        ap.error("name at least one recording (a .c3d/.trc/.bvh file or a folder of them)")
    try:
        files = find_recordings(args.recordings)
    except RecordingError as e:
        print(f"violin-import: error: {e}", file=sys.stderr)
        return 2
    single = len(files) == 1
    from violin_lightning import validate
    from violin_lightning.errors import InputError

    try:
        validate.check_import(args)
        _check_axes(args)
    except (InputError, RecordingError) as e:
        print(f"violin-import: error: {e}", file=sys.stderr)
        return 2
    for opt in ("audio", "midi", "name", "instruments"):
        if getattr(args, opt) is not None and not single:
            print(f"violin-import: error: --{opt} names one file but {len(files)} recordings were given",
                  file=sys.stderr)
            return 2
    opts = ImportOptions(
        marker_map=args.map, static=args.static, use_static=not args.no_static, audio=args.audio, midi=args.midi,
        performer=args.performer, piece=args.piece, name=args.name, units=args.units, up=args.up, fps=args.fps,
        forward=args.forward, max_gap_frames=args.max_gap_frames, max_fill_error_mm=args.max_fill_error_mm,
        lowpass_hz=args.lowpass_hz, max_residual_mm=args.max_residual_mm,
        overwrite=args.overwrite, align=not args.no_align, max_offset_s=args.max_offset_s, offset_midi=args.offset_midi,
        drift_midi_ppm=args.drift_midi_ppm, offset_mocap=args.offset_mocap, drift_mocap_ppm=args.drift_mocap_ppm,
        bvh_map=args.bvh_map, instruments=args.instruments,
    )  # fmt: skip
    failed = _import_all(files, args.out, opts, quiet=args.quiet, bar=not (single or args.quiet))
    ok = len(files) - len(failed)
    print(f"{ok} of {len(files)} recordings imported into {args.out}" + (f"; {len(failed)} failed" if failed else ""))
    if failed:
        return 2 if single else 1
    return 0


def _check_axes(args) -> None:
    """``--up`` and ``--forward`` name axes (``+z``, ``-y``, ...), and not the same one."""
    from violin_lightning.data.importers.markers import parse_axis

    up = parse_axis(args.up, "--up", "axis") if args.up else None
    if args.forward:
        i_f, _ = parse_axis(args.forward, "--forward", "axis")
        if up is not None and i_f == up[0]:
            raise RecordingError("--forward", f"{args.forward!r} lies along the up axis (--up {args.up}); "
                                 "it must be horizontal")


def _list_maps() -> int:
    """``--list-maps``: each shipped marker map and its description."""
    import yaml

    for p in sorted(MAP_DIR.glob("*.yaml")):
        try:
            desc = (yaml.safe_load(p.read_text()) or {}).get("description", "")
        except yaml.YAMLError:
            desc = "(does not parse)"
        print(f"{p.stem:24s} {desc}")
    return 0


def _import_all(files: list, out, opts, quiet: bool, bar: bool) -> list:
    """Import each recording of ``files`` into ``out`` with a progress bar, printing its report (unless ``quiet``),
    its warnings and its error; returns the recordings that failed."""
    from tqdm.auto import tqdm

    from violin_lightning.data.importers.recording import import_recording

    failed = []
    progress = tqdm(files, desc="import", unit="recording", disable=not bar)
    for f in progress:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RecordingWarning)
            warnings.simplefilter("always", UserWarning)
            try:
                res = import_recording(f, out, opts)
            except RecordingError as e:
                failed.append(f)
                print(f"violin-import: error: {e}", file=sys.stderr)
                continue
        for w in caught:
            if issubclass(w.category, (RecordingWarning, UserWarning)):
                print(f"violin-import: warning: {w.message}", file=sys.stderr)
        if not quiet:
            progress.write(res.text.rstrip())
    return failed


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
