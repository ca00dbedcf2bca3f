"""Copy a dataset of takes with their audio rendered by FluidSynth (a General MIDI violin) from their
MIDI: the same motion, MIDI and metadata, another timbre. For measuring how guided generation fares on
audio that is not the training synthesiser's, and for training on a mix of timbres.

    python scripts/retimbre.py data/demo data/demo_fs                   # FluidSynth copies only
    python scripts/retimbre.py data/demo data/demo_mix --with-originals # both timbres, to train T on

Each take ``<name>`` is written as ``<name><suffix>`` (same piece, so the same split); ``--only-pieces``
limits the copy to some pieces; ``--with-originals`` also links the original takes into ``dst``. Needs the ``fluidsynth`` CLI and a GM soundfont
(``apt install fluidsynth fluid-soundfont-gm``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from tqdm import tqdm

from violin_lightning.data.audio import fluidsynth_available, render_fluidsynth
from violin_lightning.data.score import Score
from violin_lightning.data.take import Take, find_takes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--suffix", default="_fs")
    p.add_argument("--only-pieces", nargs="*", default=None, help="copy only these pieces")
    p.add_argument("--with-originals", action="store_true", help="also hard-link the original takes into DST")
    a = p.parse_args(argv)
    if not fluidsynth_available():
        print("retimbre: error: fluidsynth or a GM soundfont is not installed", file=sys.stderr)
        return 2
    takes = find_takes(a.src)
    for d in tqdm(takes, desc="FluidSynth", unit="take"):
        t = Take.load(d)
        if a.only_pieces is not None and t.piece not in a.only_pieces:
            continue
        audio = render_fluidsynth(Score.from_pretty_midi(t.midi, name=t.piece), sample_rate=t.sample_rate, duration=t.duration)
        t.audio = audio
        t.name = d.name + a.suffix
        t.extra = dict(t.extra, audio="fluidsynth")
        t.save(a.dst / t.name)
        if a.with_originals and not (a.dst / d.name).exists():
            (a.dst / d.name).mkdir(parents=True)
            for f in d.iterdir():
                if f.is_file():
                    os.link(f, a.dst / d.name / f.name)
    print(f"{len(takes)} takes rendered with FluidSynth into {a.dst}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
