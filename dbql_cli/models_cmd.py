"""``dbql models``: list, fetch and inspect the environments' models (the env registry,
momba and SciPy are imported when the command runs)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from .errors import DbqlError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="list, fetch and inspect models")
    msub = p.add_subparsers(dest="models_cmd", required=True, metavar="{list,fetch,info}")
    msub.add_parser("list", help="the registered envs and where their models are")
    f = msub.add_parser("fetch", help="download benchmark models (checked by sha256)")
    f.add_argument("names", nargs="*", help="env names (default: all downloadable)")
    i = msub.add_parser("info", help="compile a model and show its size and optimal values")
    i.add_argument("name", help="env name or path to a .jani file")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override an env config value, e.g. --set noise=0.3",
    )
    p.set_defaults(func=run)


def _status(cfg) -> str:
    from .envs import registry

    if cfg.generator:
        return f"generated ({cfg.generator})"
    try:
        return str(registry.find_model_file(cfg))
    except DbqlError:
        return "missing (dbql models fetch " + cfg.name + ")"


def run(args: argparse.Namespace) -> int:
    from .envs import registry

    if args.models_cmd == "list":
        for name in registry.env_names():
            cfg = registry.env_config(name)
            print(f"{name:16s} {cfg.gym_id or '':24s} {_status(cfg)}")
        return 0
    if args.models_cmd == "fetch":
        names = args.names or [n for n in registry.env_names() if registry.env_config(n).url]
        failed = 0
        for name in names:
            cfg = registry.env_config(name)
            try:
                print(f"{name}: {registry.fetch(cfg)}")
            except DbqlError as exc:
                failed += 1
                print(f"{name}: {exc}", file=sys.stderr)
        return 1 if failed else 0
    bad = [item for item in args.set if "=" not in item]
    if bad:
        raise DbqlError(f"--set expects KEY=VALUE, got {bad[0]!r}")
    from omegaconf import OmegaConf

    from .envs.optimal import optimal_value

    overrides = OmegaConf.to_container(OmegaConf.from_dotlist(args.set))
    cfg = registry.env_config(args.name, **overrides)
    built = registry.build(cfg)
    model = built.model
    if model.backend != "compiled":
        raise DbqlError(f"{cfg.name} is too large to compile (env.state_limit={cfg.state_limit})")
    info = {"env": cfg.name, "source": built.source, **model.info()}
    started = time.perf_counter()
    horizon = cfg.max_steps
    for key, kind in (("optimal_goal_probability", "goal"), ("optimal_expected_return", "return")):
        info[key] = {
            str(horizon): optimal_value(model, kind, horizon),
            "unbounded": optimal_value(model, kind, None),
        }
    info["analysis_seconds"] = time.perf_counter() - started
    info["compile_seconds"] = float(model.meta.get("compile_seconds", float("nan")))
    info["load_seconds"] = built.seconds
    info["from_cache"] = built.from_cache
    info["feature_names"] = model.feature_names
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    for key, value in info.items():
        if key == "feature_names":
            value = ", ".join(value)
        elif isinstance(value, dict):
            value = ", ".join(f"H={k}: {v:.10g}" for k, v in value.items())
        elif isinstance(value, float):
            value = f"{value:.4g}"
        print(f"{key:26s} {value}")
    return 0
