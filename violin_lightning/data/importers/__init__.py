"""Bring your own recordings: marker files (C3D, TRC) or BVH skeletons, with audio and MIDI, to takes.

* :mod:`.markers` — read and write C3D (ezc3d) and TRC; units and up axis;
* :mod:`.marker_map` — marker maps (``conf/import/*.yaml``): labels to our 73 joints;
* :mod:`.processing` — gap filling, low-pass, resampling, rigid fits, template calibration;
* :mod:`.align` — the MIDI's and the mocap's clocks onto the audio's (offset, drift, sync events);
* :mod:`.bvh` — BVH skeletons through bvhio and BVH maps;
* :mod:`.recording` — one recording to one take, with its report;
* :mod:`.synthetic_markers` — the synthetic violinist as a marker recording (ground truth, example);
* :mod:`.roundtrip` — errors of an imported take against the take it came from;
* :mod:`.cli` — ``violin-import``.

See ``docs/your_own_data.md`` (the walk-through) and ``docs/importer.md`` (the reference).
"""
