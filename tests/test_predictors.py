"""The registry of predictors agrees with the configs, the networks and the baseline functions."""

from __future__ import annotations

import hydra
import pytest
from hydra import compose, initialize_config_module

from dpocc.baselines import BASELINES
from dpocc.conf import CONF_DIR, CONF_MODULE
from dpocc.predictors import PREDICTORS, baseline_keys, is_baseline, network_order, predictor


def test_every_baseline_function_has_one_entry_and_no_entry_lacks_one():
    assert baseline_keys() == tuple(BASELINES)  # same keys, same order


def test_every_network_config_has_one_entry_naming_its_class():
    configs = sorted(p.stem for p in (CONF_DIR / "model").glob("*.yaml"))
    networks = [p for p in PREDICTORS if p.kind == "network"]
    assert sorted(p.key for p in networks) == configs
    with initialize_config_module(CONF_MODULE, version_base="1.3"):
        for p in networks:
            target = compose("train", overrides=[f"model={p.key}"]).model._target_
            assert target.rsplit(".", 1)[-1] == p.model, p.key
    assert network_order()[0] == "DoubleProng"


@pytest.mark.parametrize(("name", "baseline"), [("DoubleProng", False), ("persistence", True)])
def test_a_result_model_or_a_key_finds_its_predictor(name, baseline):
    assert is_baseline(name) is baseline
    assert predictor(name) is not None and predictor("my_own_net") is None
    assert predictor("double_prong") is predictor("DoubleProng")


def test_hydra_is_left_clean():
    assert not hydra.core.global_hydra.GlobalHydra.instance().is_initialized()
