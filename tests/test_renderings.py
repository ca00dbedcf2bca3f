"""T's randomised renderings in the prepared cache (data/renderings.py) and how the data module serves
them: only T's training windows hear them, in the share configured, with their draws recorded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from tests._takes import make_dataset
from violin_lightning.data import randomise as rz
from violin_lightning.data import renderings as rd
from violin_lightning.data.datamodule import ViolinDataModule
from violin_lightning.data.take import Take
from violin_lightning.errors import InputError

CONF = str(Path(__file__).resolve().parent.parent / "conf")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("renderings")
    make_dataset(root / "data", n_performers=1, n_pieces=4, n_frames=180, fps=30)
    return root


def _dm(root, **kw):
    kw = {"window": 60, "batch_size": 4, "train_windows_per_epoch": 400, "fps": 30, "cache_dir": str(root / "cache"),
          "val_fraction": 0.25, "test_fraction": 0.25, **kw}  # fmt: skip
    dm = ViolinDataModule(str(root / "data"), **kw)
    dm.prepare_data()
    dm.setup("fit")
    return dm


def test_renderings_are_cached_with_their_draws_and_served_to_training_windows_only(data):
    plain = _dm(data)
    dm = _dm(data, renderings=2, plain_share=0.25)
    train = [t for t in dm.manifest.takes if t.split == "train"]
    assert len(train) == 2
    found = rd.load_renderings(dm.manifest, 2, 0)
    assert sorted(found) == sorted(t.name for t in train)  # the training split only
    rec = json.loads(rd.manifest_path(dm.manifest, 2, 0).read_text())
    for t in train:
        entry = found[t.name]
        mel = np.load(entry / "mel.npy")
        assert mel.shape == (2, t.n_frames, 128) and np.isfinite(mel).all()
        draws = json.loads((entry / "draws.json").read_text())
        assert draws["seeds"] == [rd.training_seed(0, t.name, k) for k in range(2)]
        assert all(0 <= s < rz.HELD_OUT_SEED for s in draws["seeds"])
        assert draws["draws"] == json.loads(json.dumps([rz.draw_conditions(s) for s in draws["seeds"]]))
        assert rec["takes"][t.name]["draws"] == draws["draws"]
        # each rendering is the score rendered under its draw, then the cache's mel
        take = Take.load(Path(t.take_dir))
        again = rd.render_take(take, dm.manifest.feature_cfg, draws["draws"][1])
        np.testing.assert_allclose(again, mel[1], rtol=0, atol=1e-3)
        own = np.load(Path(t.entry) / "mel.npy")
        assert np.abs(mel - own[None]).mean() > 0.5  # not the take's own audio

    ds, ds0 = dm._dataset("train"), plain._dataset("train")
    n = 400
    choices = [ds.rendering(g) for g in range(n)]
    assert choices == [ds.rendering(g) for g in range(n)]  # a pure function of the sample number
    assert all(ds0.rendering(g) == -1 for g in range(20))
    share = np.mean([c == -1 for c in choices])
    assert abs(share - 0.25) < 4.5 * np.sqrt(0.25 * 0.75 / n)
    assert {c for c in choices if c >= 0} == {0, 1}
    by_name = {t.name: i for i, t in enumerate(dm.manifest.takes)}
    for g in range(12):
        item, item0 = ds[g], ds0[g]
        for k in ("motion", "midi", "mask", "prev", "guide"):
            np.testing.assert_array_equal(item[k].numpy(), item0[k].numpy())  # only the audio changes
        t, s = ds.locate(g)
        r = ds.rendering(g)
        name = dm.take_names[t]
        want = np.load(Path(dm.manifest.takes[by_name[name]].entry) / "mel.npy") if r < 0 else np.load(
            found[name] / "mel.npy")[r]  # fmt: skip
        np.testing.assert_array_equal(item["mel"].numpy()[: min(60, len(want) - s)], want[s : s + 60])
    for split in ("val", "test"):  # evaluation hears the takes' own audio
        a, b = dm._dataset(split), plain._dataset(split)
        assert len(a) == len(b) > 0
        for i in range(len(a)):
            np.testing.assert_array_equal(a[i]["mel"].numpy(), b[i]["mel"].numpy())


def test_up_to_date_renderings_are_reused_and_a_new_seed_renders_anew(data):
    dm = _dm(data, renderings=2)
    entries = rd.load_renderings(dm.manifest, 2, 0)
    stamp = {n: (e / "mel.npy").stat().st_mtime_ns for n, e in entries.items()}
    dm2 = _dm(data, renderings=2)
    assert {n: (e / "mel.npy").stat().st_mtime_ns for n, e in rd.load_renderings(dm2.manifest, 2, 0).items()} == stamp
    dm3 = _dm(data, renderings=2, renderings_seed=5)
    other = rd.load_renderings(dm3.manifest, 2, 5)
    assert set(other.values()).isdisjoint(entries.values())
    a = np.load(next(iter(other.values())) / "mel.npy")
    b = np.load(entries[next(iter(other))] / "mel.npy")
    assert np.abs(a - b).mean() > 0.5
    with pytest.raises(Exception, match="randomised renderings"):
        rd.load_renderings(dm.manifest, 3, 0)


def test_bad_rendering_options_name_the_option(data):
    with pytest.raises(InputError, match="data.renderings"):
        ViolinDataModule(str(data / "data"), renderings=-1)
    with pytest.raises(InputError, match="data.plain_share"):
        ViolinDataModule(str(data / "data"), renderings=2, plain_share=1.5)


def test_renderings_reach_t_on_request_and_a_and_m_never():
    """The demo's T trains on 4 randomised renderings per take besides the takes' own audio (docs/guided.md);
    data.renderings=0 turns them off; A and M (the demo's and the paper's) always hear the takes' own audio."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        t0 = compose("train_t", overrides=["experiment=demo", "data.renderings=0"])
        t = compose("train_t", overrides=["experiment=demo"])
        a = compose("train_a", overrides=["experiment=demo"])
        m = compose("train_m", overrides=["experiment=demo"])
        p = compose("train_m", overrides=["experiment=paper"])
    assert t0.data.renderings == 0 and t.data.renderings == 4 and 0 < t.data.plain_share < 1
    assert a.data.renderings == 0 and m.data.renderings == 0 and p.data.renderings == 0


@pytest.mark.parametrize(
    ("arg", "message"),
    [("data.renderings=-1", "data.renderings must be >= 0, got -1"),
     ("data.plain_share=1.5", "data.plain_share must be <= 1, got 1.5"),
     ("data.renderings=2.5", "data.renderings must be an integer, got 2.5")],
)  # fmt: skip
def test_the_train_command_refuses_bad_rendering_options_in_one_line(arg, message, tmp_path):
    import subprocess
    import sys

    exe = Path(sys.executable).parent / "violin-train-t"
    r = subprocess.run([str(exe), "experiment=smoke", f"paths.root_dir={tmp_path}", arg], capture_output=True,
                       text=True, timeout=300)  # fmt: skip
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("violin-train-t: error:")
    assert not any(tmp_path.iterdir())  # nothing written
