"""mkdocs hook of the documentation site (mkdocs.yml): two pages made at build time.

- ``index.md``: the README (the single source of the newcomers' page), its links to
  ``docs/X`` made relative to the site, its links to other files of the repository made
  code spans (the site holds only ``docs/``).
- ``configuration.md``: the configuration reference, generated from the structured configs
  (``dbql_cli.schema.SECTIONS``: every key of every section, its type, default, allowed
  values from the field's rule, and its description: the field's comment where the
  dataclass is defined) and from the config groups of ``conf/`` (Hydra's options of each).

tests/test_docs_site.py imports this file.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import re
import tokenize
from pathlib import Path
from typing import Any

from dbql_cli import config as schema
from dbql_cli.paths import CONF_DIR, PROJECT_ROOT

# -- the README as the index page -----------------------------------------------------------

LINK = re.compile(r"\[([^\]]+)\]\((?!https?://|#|mailto:)([^)]+)\)")


def readme_page(text: str) -> str:
    """The README with ``docs/X`` links relative to the site and other relative links as code."""

    def relink(m: re.Match) -> str:
        label, target = m.groups()
        if target.startswith("docs/"):
            return f"[{label}]({target.removeprefix('docs/')})"
        return f"`{target}`" if label.strip("`") == target else f"{label} (`{target}`)"

    return LINK.sub(relink, text)


# -- descriptions: the comments of the dataclass fields ----------------------------------------


@functools.cache
def _comments(path: str) -> dict[tuple[str, str], str]:
    """(class, field) → the field's comment in ``path``: the comment on the field's lines, else
    the comment lines just above it (joined)."""
    source = Path(path).read_text(encoding="utf-8")
    comments = {
        tok.start[0]: tok.string.lstrip("#").strip()
        for tok in tokenize.generate_tokens(io.StringIO(source).readline)
        if tok.type == tokenize.COMMENT
    }
    lines = source.splitlines()
    found: dict[tuple[str, str], str] = {}
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.ClassDef):
            continue
        for stmt in node.body:
            if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
                continue
            own = [comments[n] for n in range(stmt.lineno, stmt.end_lineno + 1) if n in comments]
            above, n = [], stmt.lineno - 1
            while n in comments and lines[n - 1].lstrip().startswith("#"):
                above.insert(0, comments[n])
                n -= 1
            found[node.name, stmt.target.id] = " ".join(own or above)
    return found


def description(cls: type, name: str) -> str:
    """The description of field ``name`` of ``cls``: the comment of the nearest class of its
    MRO that has one ("" if none)."""
    for klass in cls.__mro__:
        if dataclasses.is_dataclass(klass) and name in klass.__dict__.get("__annotations__", {}):
            text = _comments(inspect.getsourcefile(klass)).get((klass.__name__, name), "")
            if text:
                return text
    return ""


# -- the configuration reference ------------------------------------------------------------


def _value(v: Any) -> str:
    if v is dataclasses.MISSING or v == "???":
        return "required"
    if v is None or isinstance(v, bool):
        return {None: "null", True: "true", False: "false"}[v]
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def _default(f: dataclasses.Field) -> Any:
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def _option(cls: type) -> str:
    """The group option a schema belongs to: its ``name`` default (``dqn``), else the class name."""
    name = next((f.default for f in dataclasses.fields(cls) if f.name == "name"), None)
    return name if isinstance(name, str) and name != "???" else cls.__name__


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("<", "&lt;").replace("\n", " ")


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def groups() -> dict[str, list[str]]:
    """Every config group of ``conf/`` (directories holding YAML files) → its options, as Hydra
    sees them (plugins add options to groups such as ``hydra/launcher``)."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    names = sorted({str(p.parent.relative_to(CONF_DIR)) for p in CONF_DIR.rglob("*.yaml")} - {"."})
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        return {g: loader.get_group_options(g) for g in names}


def _option_summary(group: str, option: str) -> str:
    """The first sentence of an option file's leading comment (``@package`` lines skipped), or
    the Hydra plugin that provides the option."""
    path = CONF_DIR / group / f"{option}.yaml"
    if not path.is_file():
        from hydra.core.config_store import ConfigStore

        return f"Hydra's `{ConfigStore.instance().load(f'{group}/{option}.yaml').provider}` plugin"
    lines: list[str] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        text = line.lstrip("#").strip()
        if text.startswith("@package"):
            continue
        if not line.startswith("#") or not text or (lines and (text[0].isupper() or lines[-1].endswith("."))):
            break
        lines.append(text)
    return re.split(r"\.\s+(?=[A-Z])", " ".join(lines))[0].rstrip(";:,")


def _keys_table(section: str, classes: list[type]) -> list[str]:
    """One row per key of the section's schemas (the union over a group's options)."""
    several = len(classes) > 1
    rows: dict[str, list[tuple[type, dataclasses.Field]]] = {}
    for cls in classes:
        for f in dataclasses.fields(cls):
            rows.setdefault(f.name, []).append((cls, f))
    head = "| key | type | default | allowed | description |" + (" options |" if several else "")
    out = [head, "|" + "---|" * (6 if several else 5)]
    for name, found in rows.items():
        key = f"{section}.{name}" if section else name
        cls, f = found[0]
        defaults: dict[str, list[str]] = {}
        for c, g in found:
            defaults.setdefault(_value(_default(g)), []).append(_option(c))
        if len(defaults) == 1:
            default = _code(next(iter(defaults)))
        elif all([v] == opts for v, opts in defaults.items()):
            default = "the option's name"
        else:
            default = "; ".join(f"`{v}` ({', '.join(opts)})" for v, opts in defaults.items())
        allowed = schema.allowed_values(key) or ""
        if section == "" and name in schema.SECTIONS:
            default, allowed = "", f"the [{name}](#{name}) section"
        row = [_code(key), _code(str(f.type)), default, _cell(allowed), _cell(description(cls, name))]
        if several:
            opts = [_option(c) for c, _ in found]
            row.append("all" if len(opts) == len(classes) else ", ".join(opts))
        out.append("| " + " | ".join(row) + " |")
    return out


def config_reference() -> str:
    """The Markdown of the configuration reference page."""
    group_options = groups()
    out = [
        "# Configuration reference",
        "",
        "Generated at build time from the structured configs (`dbql_cli/config.py`: each key's",
        "type, default and allowed values from its dataclass field, its description from the",
        "field's comment) and from the config groups of `conf/`. `dbql run --help` prints the",
        "composed defaults; set a key with `key=value`, choose a group's option with",
        "`group=option` (presets: `+experiment=NAME`). A wrong name, type or range stops at",
        "start-up with one line naming the allowed values.",
        "",
        "A group option's YAML file may set other defaults than the schema's (e.g. each",
        "`conf/env/*.yaml` names its model); `dbql run --help env=NAME` shows the composed values.",
        "",
        "## Top-level keys",
        "",
        *_keys_table("", [schema.Config]),
    ]
    for section, classes in schema.SECTIONS.items():
        out += ["", f"## {section}", ""]
        if len(classes) > 1:
            out += [
                f"The keys of every option of the `{section}` group; *options* names those that have it.",
                "",
            ]
        out += _keys_table(section, classes)
    out += ["", "## Config groups", "", "Every group of `conf/` and its options.", ""]
    for group, options in group_options.items():
        out += [f"### {group}", "", "| option | summary |", "|---|---|"]
        out += [f"| `{o}` | {_cell(_option_summary(group, o))} |" for o in options]
        out.append("")
    return "\n".join(out) + "\n"


# -- the mkdocs events ------------------------------------------------------------------------


def on_files(files: Any, config: Any) -> Any:
    from mkdocs.structure.files import File

    readme = (PROJECT_ROOT / "README.md").read_text(encoding="utf-8")
    files.append(File.generated(config, "index.md", content=readme_page(readme)))
    files.append(File.generated(config, "configuration.md", content=config_reference()))
    return files


def on_config(config: Any) -> Any:
    """docs/tracking.md (experiment tracking, where it exists) joins the nav after the reference."""
    if (Path(config.docs_dir) / "tracking.md").is_file() and "tracking.md" not in str(config.nav):
        at = next(i for i, item in enumerate(config.nav) if "configuration.md" in str(item)) + 1
        config.nav.insert(at, {"Experiment tracking": "tracking.md"})
    return config
