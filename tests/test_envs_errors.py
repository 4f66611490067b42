"""Bad input to the env layer: one-line errors, exit code 2, no traceback; broken cache
entries are rebuilt, never used."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import model_file

from dbql_cli import cli
from dbql_cli.envs import cache, registry


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, *fragments: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("dbql: error: ")
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0]


def test_unknown_env_lists_known_ones(capsys):
    code, _, err = run_cli(capsys, "models", "info", "elevatorz")
    assert_one_line_error(code, err, "unknown env 'elevatorz'", "elevators", "racetrack", "gridworld")


def test_missing_model_file_says_where_it_looked_and_how_to_fetch(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("DBQL_MODEL_PATH", str(tmp_path / "nowhere"))
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path / "cache"))
    code, _, err = run_cli(capsys, "models", "info", "elevators")
    assert_one_line_error(
        code, err, "elevators.a-3-3.jani not found", str(tmp_path / "nowhere"), "dbql models fetch elevators"
    )


def test_malformed_json(capsys, tmp_path):
    bad = tmp_path / "bad.jani"
    bad.write_text('{"jani-version": 1, "name": ')
    code, _, err = run_cli(capsys, "models", "info", str(bad))
    assert_one_line_error(code, err, "is not valid JSON")


def test_malformed_jani(capsys, tmp_path):
    bad = tmp_path / "bad.jani"
    bad.write_text(json.dumps({"jani-version": 1, "name": "x", "type": "mdp", "automata": "nope"}))
    code, _, err = run_cli(capsys, "models", "info", str(bad))
    assert_one_line_error(code, err, "is not a valid JANI model")


def test_unknown_property_lists_the_models_properties(capsys):
    code, _, err = run_cli(capsys, "models", "info", "cdrive2", "--set", "property=speed")
    assert_one_line_error(code, err, "unknown property 'speed'", "goal")


def test_non_reach_avoid_property(capsys, tmp_path):
    jani = json.loads(model_file("cdrive.2.jani").read_text())
    jani["properties"].append(
        {
            "name": "always",
            "expression": {
                "op": "filter",
                "fun": "values",
                "states": {"op": "initial"},
                "values": {"op": "Pmax", "exp": {"op": "G", "exp": True}},
            },
        }
    )
    path = tmp_path / "g.jani"
    path.write_text(json.dumps(jani))
    code, _, err = run_cli(capsys, "models", "info", str(path), "--set", "property=always")
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "always" in err and ("not a reach-avoid" in err or "not a valid JANI" in err)


def test_missing_parameter_value(capsys):
    code, _, err = run_cli(capsys, "models", "info", str(model_file("firewire_dl.jani")))
    assert_one_line_error(
        code, err, "missing value for model parameter(s) deadline, delay", "env.parameters."
    )


def test_unknown_parameter(capsys):
    code, _, err = run_cli(capsys, "models", "info", "cdrive2", "--set", "parameters.speed=3")
    assert_one_line_error(code, err, "unknown model parameter(s) speed")


def test_invalid_semantics_option(capsys):
    code, _, err = run_cli(capsys, "models", "info", "cdrive2", "--set", "actions=edges")
    assert_one_line_error(code, err, "env.actions='edges'", "edge, label")


def test_checksum_mismatch_of_a_downloaded_model(capsys, monkeypatch, tmp_path):
    tampered = model_file("elevators.a-3-3.jani").read_text().replace('"var0"', '"var00"', 1)
    monkeypatch.setenv("DBQL_MODEL_PATH", "")
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "elevators.a-3-3.jani").write_text(tampered)
    code, _, err = run_cli(capsys, "models", "info", "elevators")
    assert_one_line_error(code, err, "checksum mismatch", "718747b7e69c")


def test_fetch_without_network_fails_cleanly(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("DBQL_MODEL_PATH", "")  # not already available locally
    cfg = registry.env_config("cdrive2", url="http://127.0.0.1:9/cdrive.2.jani")
    with pytest.raises(registry.DbqlError, match="cannot download"):
        registry.fetch(cfg, timeout=2)
    assert not (tmp_path / "models" / "cdrive.2.jani").exists()


def test_fetch_rejects_wrong_checksum(monkeypatch, tmp_path):
    src = tmp_path / "cdrive.2.jani"
    shutil.copy(model_file("cdrive.2.jani"), src)
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("DBQL_MODEL_PATH", "")
    cfg = registry.env_config("cdrive2", url=src.as_uri(), sha256="0" * 64)
    with pytest.raises(registry.DbqlError, match="checksum mismatch"):
        registry.fetch(cfg)
    assert not (tmp_path / "cache" / "models" / "cdrive.2.jani").exists()
    good = registry.fetch(registry.env_config("cdrive2", url=src.as_uri()))
    assert good == tmp_path / "cache" / "models" / "cdrive.2.jani"
    assert good.read_bytes() == src.read_bytes()


def test_fetch_skips_a_model_already_on_the_search_path(monkeypatch, tmp_path):
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))
    found = registry.fetch(registry.env_config("cdrive2", url="http://127.0.0.1:9/unreachable"))
    assert found == model_file("cdrive.2.jani")


@pytest.mark.parametrize("damage", ["truncate", "garbage", "wrong_key"])
def test_broken_cache_entry_is_rebuilt_not_used(monkeypatch, tmp_path, damage):
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))
    cfg = registry.env_config("cdrive3")
    first = registry.build(cfg)
    assert not first.from_cache
    entry = next((tmp_path / "compiled").glob("*.npz"))
    data = entry.read_bytes()
    if damage == "truncate":
        entry.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        entry.write_bytes(b"\0" * 100)
    else:
        other = next((tmp_path / "compiled").glob("*.npz"))
        key = other.stem
        m = first.model
        m.meta = dict(m.meta)
        cache.save(m, "f" * 32)
        shutil.move(tmp_path / "compiled" / ("f" * 32 + ".npz"), entry)
        assert key == entry.stem
    again = registry.build(cfg)
    assert not again.from_cache
    np.testing.assert_array_equal(again.model.out_prob, first.model.out_prob)
    assert registry.build(cfg).from_cache  # rebuilt entry is good
