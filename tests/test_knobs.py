"""Every knob is in the config: each argument of the classes the configs instantiate (M, A, T, the data module) is
a key of its config node, so that none is reachable only from Python, and every key of a node is an argument."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest
import yaml

CONF = Path(__file__).resolve().parents[1] / "conf"
# (the file that names the class, the config that composes it, the node's key)
NODES = [("model/m.yaml", "train_m", "model"), ("model/a.yaml", "train_a", "model"),
         ("model/t.yaml", "train_t", "model"), ("data/synthetic.yaml", "train_m", "data")]  # fmt: skip
M_NODES = {"net": "long_skip", "diffusion": "cosine", "loss": "paper"}


def _target(node):
    mod, _, name = node["_target_"].rpartition(".")
    return getattr(importlib.import_module(mod), name)


def _composed(config: str, key: str, overrides=()) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(str(CONF), version_base=None):
        cfg = compose(config, overrides=list(overrides))
    return OmegaConf.to_container(cfg[key], resolve=False)


def _params(cls) -> list[str]:
    return [p for p, v in inspect.signature(cls.__init__).parameters.items()
            if p != "self" and v.kind not in (v.VAR_POSITIONAL, v.VAR_KEYWORD)]  # fmt: skip


@pytest.mark.parametrize(("path", "config", "key"), NODES)
def test_every_constructor_argument_is_a_config_key(path, config, key):
    node = _composed(config, key)
    assert node["_target_"] == yaml.safe_load((CONF / path).read_text())["_target_"]
    params = _params(_target(node))
    keys = set(node) - {"_target_"}
    assert [p for p in params if p not in keys] == [], f"conf/{path} lacks these arguments"
    assert sorted(keys - set(params)) == [], f"conf/{path} holds keys its class does not take"


def test_the_check_sees_a_missing_key():
    """The same comparison on M's node without one key reports that key."""
    node = _composed("train_m", "model")
    del node["val_seed"]
    assert [p for p in _params(_target(node)) if p not in node] == ["val_seed"]


def test_m_composes_its_net_diffusion_and_loss_nodes():
    """m.yaml holds none of the keys of its three nodes; the nodes share no key, and together with m.yaml's own
    keys they are M's arguments. A node is swapped whole: model/diffusion=linear gives the linear schedule."""
    own = set(yaml.safe_load((CONF / "model/m.yaml").read_text())) - {"defaults", "_target_"}
    parts = {g: set(yaml.safe_load((CONF / f"model/{g}/{o}.yaml").read_text())) for g, o in M_NODES.items()}
    assert yaml.safe_load((CONF / "model/m.yaml").read_text())["defaults"][:3] == [{g: o} for g, o in M_NODES.items()]
    seen = set(own)
    for g, keys in parts.items():
        assert keys and not keys & seen, f"conf/model/{g}/ repeats {sorted(keys & seen)}"
        seen |= keys
    assert seen == set(_composed("train_m", "model")) - {"_target_"}
    assert {"d_model", "n_enc", "n_dec"} <= parts["net"] and {"timesteps", "schedule"} <= parts["diffusion"]
    assert {"lambda_ard", "loss_weights"} <= parts["loss"]
    assert _composed("train_m", "model")["schedule"] == "cosine"
    assert _composed("train_m", "model", ["model/diffusion=linear"])["schedule"] == "linear"
    # The paper's experiment still reaches into the composed keys.
    paper = _composed("train_m", "model", ["experiment=paper"])
    assert (paper["d_model"], paper["lambda_ard"], paper["schedule"]) == (512, 1.0, "cosine")


@pytest.mark.parametrize(("weights", "message"), [
    ({"bone": -1.0}, r"model\.loss_weights\.bone must be a finite number >= 0, got -1\.0"),
    ({"elbow": 1.0}, r"model\.loss_weights: unknown loss term\(s\) \['elbow'\]"),
    ([1.0, 2.0], r"model\.loss_weights must be a mapping"),
])  # fmt: skip
def test_bad_loss_weights_are_one_input_error_naming_the_key(weights, message, tmp_path):
    from tests.conftest import compose_config
    from violin_lightning import validate
    from violin_lightning.errors import InputError

    cfg = compose_config("train_m", tmp_path)
    validate.check_model(cfg.model, "m")  # the shipped weights pass
    cfg.model.loss_weights = weights
    with pytest.raises(InputError, match=message):
        validate.check_model(cfg.model, "m")
