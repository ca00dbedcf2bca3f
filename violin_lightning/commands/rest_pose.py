"""``python -m violin_lightning.commands.rest_pose``: draw the rest-pose take from two cameras into
``docs/rest_pose.png``."""

from __future__ import annotations

import argparse
from pathlib import Path

from violin_lightning.data.rest_pose import rest_pose_take
from violin_lightning.render import render_frames


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=Path("docs/rest_pose.png"), help="PNG to write")
    p.add_argument("--cameras", nargs="+", default=["side", "front"], help="camera names (rows)")
    p.add_argument("--frames", nargs="+", type=int, default=[30], help="frames of the take (rows)")
    p.add_argument("--panel-height", type=float, default=6.0, help="height of one panel (inches)")
    p.add_argument("--dpi", type=int, default=110)
    args = p.parse_args(argv)
    take = rest_pose_take()
    frames = [(take.joints[i], take.bow[i], take.violin[i]) for i in args.frames]
    titles = [f"frame {i}" for i in args.frames] if len(args.frames) > 1 else None
    path = render_frames(
        frames, args.out, cameras=args.cameras, titles=titles, cameras_as_columns=True,
        panel_height=args.panel_height, dpi=args.dpi,
        suptitle="rest-pose take: open A string, mid-bow, left hand in first position",
    )  # fmt: skip
    print(path)
    return path


if __name__ == "__main__":
    main()
