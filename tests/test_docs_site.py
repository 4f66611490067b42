"""The documentation site (mkdocs.yml, docs/hooks/site.py): every key of every structured-config
section has a description and a row in the generated configuration reference, and the site
builds with ``mkdocs build --strict`` (broken links, missing anchors or pages fail)."""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import subprocess
import sys

import pytest

from dbql_cli import config
from dbql_cli.paths import CONF_DIR, PROJECT_ROOT

spec = importlib.util.spec_from_file_location("docs_site_hook", PROJECT_ROOT / "docs" / "hooks" / "site.py")
site = importlib.util.module_from_spec(spec)
spec.loader.exec_module(site)

KEYS = [("", config.Config, f.name) for f in dataclasses.fields(config.Config)] + [
    (section, cls, f.name)
    for section, classes in config.SECTIONS.items()
    for cls in classes
    for f in dataclasses.fields(cls)
]


@pytest.fixture(scope="module")
def reference() -> str:
    return site.config_reference()


@pytest.mark.parametrize(("section", "cls", "name"), KEYS, ids=[f"{c.__name__}.{n}" for _, c, n in KEYS])
def test_every_key_is_described_and_listed(reference, section, cls, name):
    assert site.description(cls, name), f"{cls.__name__}.{name} has no comment (its description)"
    key = f"{section}.{name}" if section else name
    assert f"| `{key}` |" in reference, f"{key} is missing from the configuration reference"


def test_reference_lists_every_group_option(reference):
    for path in CONF_DIR.rglob("*.yaml"):
        if path.parent != CONF_DIR:
            group = path.parent.relative_to(CONF_DIR)
            assert f"### {group}" in reference and f"| `{path.stem}` |" in reference, path


def test_descriptions_come_from_field_comments():
    assert site.description(config.EnvConfig, "max_steps").startswith("T: decisions per episode")
    assert site.description(config.DQNConfig, "lr") == "Adam's learning rate"  # inherited
    assert site.description(config.GoExploreRNDConfig, "return_epsilon").startswith("Probability of")


def test_readme_links_relative_to_the_site():
    text = (
        "[docs/models.md](docs/models.md), [a](docs/x.md#y), [CHANGELOG.md](CHANGELOG.md), [w](https://a.b)"
    )
    assert (
        site.readme_page(text) == "[docs/models.md](models.md), [a](x.md#y), `CHANGELOG.md`, [w](https://a.b)"
    )


def test_mkdocs_build_strict(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=PROJECT_ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert (tmp_path / "site" / "configuration" / "index.html").is_file()
    index = (tmp_path / "site" / "index.html").read_text(encoding="utf-8")
    assert "Set-up: two commands" in index  # the README
