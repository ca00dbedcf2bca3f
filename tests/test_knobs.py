"""Every knob is in the config: each argument of the classes the configs instantiate (M, A, T, the data module) is
a key of its config node, so that none is reachable only from Python, and every key of a node is an argument."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest
import yaml

CONF = Path(__file__).resolve().parents[1] / "conf"
NODES = ["model/m.yaml", "model/a.yaml", "model/t.yaml", "data/synthetic.yaml"]


def _target(node: dict):
    mod, _, name = node["_target_"].rpartition(".")
    return getattr(importlib.import_module(mod), name)


@pytest.mark.parametrize("path", NODES)
def test_every_constructor_argument_is_a_config_key(path):
    node = yaml.safe_load((CONF / path).read_text())
    params = [p for p, v in inspect.signature(_target(node).__init__).parameters.items()
              if p != "self" and v.kind not in (v.VAR_POSITIONAL, v.VAR_KEYWORD)]  # fmt: skip
    keys = set(node) - {"_target_", "defaults"}
    assert [p for p in params if p not in keys] == [], f"conf/{path} lacks these arguments"
    assert sorted(keys - set(params)) == [], f"conf/{path} holds keys its class does not take"


def test_the_check_sees_a_missing_key():
    """The same comparison on m.yaml without one key reports that key."""
    node = yaml.safe_load((CONF / "model/m.yaml").read_text())
    del node["val_seed"]
    params = [p for p in inspect.signature(_target(node).__init__).parameters if p != "self"]
    assert [p for p in params if p not in node] == ["val_seed"]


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
