"""Compiled decision MDPs against the QVBS reference numbers and Storm (spec §2)."""

from __future__ import annotations

import json

import pytest
from conftest import SHARED_MODELS, model_file

from dbql_cli.envs import registry
from dbql_cli.envs.optimal import optimal_value

# env → (QVBS index file, model file, open parameter values, actions)
QVBS = {
    "elevators": ("elevators.index.json", "elevators.a-3-3.jani", {}, 41),
    "blocksworld": ("blocksworld.index.json", "blocksworld.5.jani", {}, 260),
    "cdrive": ("cdrive.index.json", "cdrive.6.jani", {}, 523),
    "cdrive2": ("cdrive.index.json", "cdrive.2.jani", {}, 45),
    "cdrive3": ("cdrive.index.json", "cdrive.3.jani", {}, 116),
    "firewire": ("firewire_dl.index.json", "firewire_dl.jani", {"delay": 3, "deadline": 800}, 24),
}


def reference(index_file: str, model: str, params: dict) -> tuple[int, float]:
    """(Storm's state count, reference result) from the QVBS index.json."""
    index = json.loads((SHARED_MODELS / index_file).read_text())
    for f in index["files"]:
        if f["file"] != model:
            continue
        for opv in f["open-parameter-values"]:
            values = {v["name"]: v["value"] for v in opv.get("values", [])}
            if values == params:
                states = [s["number"] for s in opv["states"] if s.get("note") == "Storm"][0]
                value = opv["results"][0]["value"]
                return states, float(value["approx"] if isinstance(value, dict) else value)
    raise LookupError(model)


@pytest.fixture(scope="module", params=sorted(QVBS))
def built(request):
    name = request.param
    model_file(QVBS[name][1])
    return name, registry.build(registry.env_config(name)).model


def test_state_and_action_counts_match_qvbs(built):
    name, model = built
    index_file, file, params, actions = QVBS[name]
    states, _ = reference(index_file, file, params)
    assert model.num_states == states
    assert model.num_actions == actions


def test_unbounded_pmax_matches_qvbs(built):
    name, model = built
    index_file, file, params, _ = QVBS[name]
    _, value = reference(index_file, file, params)
    pmax = optimal_value(model, "goal", None)
    if name == "firewire":
        # The file's property is Pmin (0.9755); the best policy reaches the goal surely.
        assert value == pytest.approx(0.975494384765625)
        assert pmax == pytest.approx(1.0, abs=1e-9)
        assert optimal_value(model, "goal", 100) == pytest.approx(0.25, abs=1e-9)
    else:
        assert pmax == pytest.approx(value, abs=1e-6)


def test_storm_agrees_on_states_and_pmax(built, tmp_path):
    stormpy = pytest.importorskip("stormpy")
    name, model = built
    _, file, params, _ = QVBS[name]
    # Storm gets the same file with the parameters filled in and Pmax for the files'
    # Pmin properties (firewire), so both tools answer the same question.
    jani = json.loads(model_file(file).read_text())
    for const in jani.get("constants", []):
        if const["name"] in params:
            const["value"] = params[const["name"]]
    path = tmp_path / file
    path.write_text(json.dumps(jani).replace('"Pmin"', '"Pmax"'))
    program, properties = stormpy.parse_jani_model(str(path))
    prop = [p for p in properties if p.get_name() == registry.env_config(name).property]
    storm_model = stormpy.build_model(program, prop)
    result = stormpy.model_checking(storm_model, prop[0])
    assert storm_model.nr_states == model.num_states
    storm_value = result.get_value(storm_model.initial_states[0])
    assert optimal_value(model, "goal", None) == pytest.approx(storm_value, abs=1e-6)
