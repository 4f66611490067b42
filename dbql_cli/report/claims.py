"""Claims as data (issue 21): ``dbql report --claims NAME|PATH`` reads a claims file
(``conf/claims/<name>.yaml``: each claim's sentence and source, preset, cell and expected
outcome) and evaluates each claim on the runs loaded; the file's keys and the verdicts'
rules: docs/results.md."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ..config import SECTIONS, schema_field
from ..errors import DbqlError
from ..paths import CONF_DIR
from . import analysis
from .load import Filter, first_line
from .seedstats import iqm, poi_bootstrap, scores, stratified_bootstrap

CLAIMS_DIR = CONF_DIR / "claims"
OUTCOMES = ("learns", "does_not_learn", "reaches", "improves_with_n", "better_than", "faster_than")
_CLAIM_KEYS = set("id line says preset setting cell expect seeds measure axis threshold".split())
_CELL_GROUPS = {"env": "env", "agent": "agent", "exploration": "exploration"}
_STRENGTH = {"strict": 2, "partial": 1, "none": 0, "n/a": -1}


@dataclasses.dataclass(frozen=True)
class Claim:
    """One checkable claim of a claims file."""

    id: str
    source: str  # "<file>, l. N"
    says: str
    preset: str | None
    setting: str
    cell: dict[str, Any]
    outcome: str
    argument: Any  # improves_with_n: strict|partial; better_than/faster_than: the other cell
    seeds: int | None
    measure: str
    axis: str
    threshold: float | None


def _names(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def _one_of(where: str, what: str, value: Any, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise DbqlError(f"{where}: unknown {what} {value!r}; allowed: {', '.join(allowed)}")


def _check_cell(cell: Any, where: str) -> dict[str, Any]:
    if not isinstance(cell, dict) or not cell:
        raise DbqlError(f"{where}: a cell is a mapping such as {{env: elevators, agent: dbql}}, got {cell!r}")
    for key, value in cell.items():
        values = value if isinstance(value, list) else [value]
        if key in _CELL_GROUPS:
            for v in values:
                _one_of(where, key, str(v), _names(_CELL_GROUPS[key]))
        elif key == "n":
            if not all(isinstance(v, int) and v >= 1 for v in values):
                raise DbqlError(f"{where}: n must be an integer >= 1 or a list of them, got {value!r}")
        else:
            if "." not in str(key) or schema_field(str(key)) is None:
                allowed = ", ".join([*_CELL_GROUPS, "n", *(f"{s}.<key>" for s in SECTIONS)])
                raise DbqlError(f"{where}: unknown cell key {key!r}; allowed: {allowed}")
    return dict(cell)


def _parse_claim(raw: Any, i: int, source: str, defaults: dict[str, Any]) -> Claim:
    if not isinstance(raw, dict):
        raise DbqlError(f"claim {i + 1}: expected a mapping, got {type(raw).__name__}")
    where = f"claim {raw.get('id', i + 1)}"
    for key in sorted(set(raw) - _CLAIM_KEYS)[:1]:
        _one_of(where, "key", key, sorted(_CLAIM_KEYS))
    for key in ("id", "says", "cell", "expect"):
        if key not in raw:
            raise DbqlError(f"{where}: missing key {key!r}")
    expect = raw["expect"]
    single = isinstance(expect, dict) and len(expect) == 1
    outcome, argument = next(iter(expect.items())) if single else (expect, None)
    _one_of(where, "outcome", outcome, OUTCOMES)
    if outcome == "improves_with_n" and argument not in ("strict", "partial"):
        raise DbqlError(f"{where}: improves_with_n takes strict or partial, got {argument!r}")
    if outcome in ("better_than", "faster_than"):
        argument = _check_cell(argument, f"{where}: {outcome}")
    elif outcome != "improves_with_n" and argument is not None:
        raise DbqlError(f"{where}: {outcome} takes no argument, got {argument!r}")
    measure, axis = raw.get("measure", defaults.get("measure", "grp")), raw.get("axis", "episodes")
    _one_of(where, "measure", measure, analysis.MEASURES)
    _one_of(where, "axis", axis, analysis.AXES)
    seeds = raw.get("seeds")
    if seeds is not None and not (isinstance(seeds, int) and seeds >= 1):
        raise DbqlError(f"{where}: seeds must be an integer >= 1, got {seeds!r}")
    preset, line, threshold = raw.get("preset"), raw.get("line"), raw.get("threshold")
    if preset is not None:
        _one_of(where, "preset", preset, _names("experiment"))
    return Claim(
        id=str(raw["id"]),
        source=f"{source}, l. {line}" if line is not None else source,
        says=str(raw["says"]).strip(),
        preset=preset,
        setting=str(raw.get("setting") or ""),
        cell=_check_cell(raw["cell"], where),
        outcome=outcome,
        argument=argument,
        seeds=seeds,
        measure=measure,
        axis=axis,
        threshold=None if threshold is None else float(threshold),
    )


def resolve(name_or_path: str) -> Path:
    """A claims file: a name under ``conf/claims/``, or a path."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    named = CLAIMS_DIR / f"{name_or_path}.yaml"
    if named.is_file():
        return named
    raise DbqlError(
        f"--claims {name_or_path}: no such file and no conf/claims/{name_or_path}.yaml; "
        f"available: {', '.join(p.stem for p in sorted(CLAIMS_DIR.glob('*.yaml'))) or 'none'}"
    )


def read(name_or_path: str) -> list[Claim]:
    """The claims of a claims file, validated; a one-line DbqlError naming the first problem."""
    path = resolve(name_or_path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise DbqlError(f"claims file {path}: unreadable ({first_line(exc)})") from None
    if not isinstance(data, dict) or not isinstance(data.get("claims"), list) or not data["claims"]:
        raise DbqlError(f"claims file {path}: expected a mapping with a non-empty list 'claims'")
    for key in sorted(set(data) - {"source", "measure", "claims"})[:1]:
        _one_of(f"claims file {path}", "key", key, ("source", "measure", "claims"))
    source = str(data.get("source", path.name))
    try:
        claims = [_parse_claim(raw, i, source, data) for i, raw in enumerate(data["claims"])]
    except DbqlError as exc:
        raise DbqlError(f"claims file {path}: {exc}") from None
    ids = [c.id for c in claims]
    dup = next((i for i in ids if ids.count(i) > 1), None)
    if dup is not None:
        raise DbqlError(f"claims file {path}: claim id {dup!r} appears twice")
    return claims


def cell_label(cell: dict[str, Any]) -> str:
    head = "/".join(str(cell[k]) for k in ("env", "agent", "exploration") if k in cell)
    rest = [f"{k}={v}" for k, v in cell.items() if k not in _CELL_GROUPS]
    return " ".join([head, *rest]) if head else " ".join(rest)


def _where(claim: Claim, cell: dict[str, Any]) -> str:
    return cell_label(cell) + (f" in {claim.preset}" if claim.preset else "")


def _groups(a: analysis.Analysis, claim: Claim, cell: dict[str, Any]) -> list[str]:
    """The report's configurations (groups) whose runs match ``cell`` in the claim's preset."""
    filters = [
        Filter.parse(f"{k}={','.join(str(v) for v in (val if isinstance(val, list) else [val]))}")
        for k, val in cell.items()
    ]
    if claim.preset is not None:
        filters.append(Filter("experiment.name", (claim.preset,)))
    runs = a.rs.runs
    hit = [all(f.matches(flat) for f in filters) for flat in runs["config"]] if not runs.empty else []
    return list(dict.fromkeys(runs.loc[hit, "group"])) if any(hit) else []


def _seeds(a: analysis.Analysis, groups: list[str], measure: str) -> list[pd.DataFrame]:
    return [s for g in groups if measure in a.dsmc.get(g, {}) for s in a.dsmc[g][measure].seeds.values()]


def _measure(measure: str) -> str:
    return "GRP" if measure == "grp" else measure


def _fmt(values: Any, digits: int = 2) -> str:
    return ", ".join("never" if math.isinf(v) else f"{v:.{digits}f}" for v in values)


@dataclasses.dataclass
class Finding:
    verdict: str
    shows: str
    reason: str
    rule: str
    seed_values: list[float] = dataclasses.field(default_factory=list)
    iqm: tuple[float, float, float] = (math.nan, math.nan, math.nan)


def _no_threshold() -> Finding:
    return Finding("inconclusive", "—", "no threshold (give the claim a threshold)", "")


def _not_run(what: str) -> Finding:
    return Finding("not run", "—", f"no runs of {what}", "")


def _single(a: analysis.Analysis, claim: Claim, cell: dict[str, Any]) -> tuple[list[str], Finding | None]:
    groups = _groups(a, claim, cell)
    where = _where(claim, cell)
    if not groups or not _seeds(a, groups, claim.measure):
        return groups, _not_run(where + " with DSMC results" if groups else where)
    if len(groups) > 1 and not any(isinstance(v, list) for v in cell.values()):
        why = f"the cell matches {len(groups)} configurations ({'; '.join(groups)}); name the setting"
        return groups, Finding("inconclusive", "—", why + " that tells them apart", "")
    return groups, None


def _per_seed(claim: Claim, a: analysis.Analysis, env: str, seeds: list[pd.DataFrame]) -> Finding:
    p, m = a.params, claim.measure
    finals = scores(seeds)
    ci = stratified_bootstrap(iqm, finals, p.bootstrap_reps, p.bootstrap_seed)
    need = claim.seeds or len(seeds)
    h = f"{_measure(m)} at H = {a.horizon.get(env)}"
    if claim.outcome == "reaches":
        thr = _threshold(claim, a, env)
        if thr is None:
            return _no_threshold()
        best = [float(s["value"].max()) for s in seeds]
        support = sum(b >= thr for b in best)
        shows = f"best {h} per seed: {_fmt(best)}; {support}/{len(seeds)} seeds reach {thr:.3g}"
        rule = f"reaches: some checkpoint ≥ {thr:.3g}; reproduced if ≥ {need} seeds do, contradicted if none"
        return _count_verdict(support, need, len(seeds), shows, rule, list(best), ci)
    floor = analysis.floor(a, env, m)
    learned = [analysis.seed_learned(s, floor, p) for s in seeds]
    positive = claim.outcome == "learns"
    support = sum(v == positive for v in learned)
    shows = (
        f"final {h} per seed: {_fmt(finals)}; {sum(learned)}/{len(seeds)} seeds stay above the floor "
        f"{floor:.3g} at the end; IQM {ci[0]:.2f} [{ci[1]:.2f}, {ci[2]:.2f}]"
    )
    rule = (
        f"{claim.outcome}: a seed learns if its checkpoints stay > {floor:.3g} (random + tie) on the last "
        f"{p.learned_min_tail:.0%} of training; reproduced if ≥ {need} seeds {'do' if positive else 'do not'} "
        "and the IQM CI agrees; contradicted if none and the CI lies on the other side"
    )
    above, below = ci[1] > floor, ci[2] <= floor
    agrees, opposes = (above, not above and below) if positive else (not above, above)
    finding = _count_verdict(support, need, len(seeds), shows, rule, list(finals), ci)
    shown = {"contradicted": (opposes, "no seed shows it"), "reproduced": (agrees, "the seeds show it")}
    ci_agrees, what = shown.get(finding.verdict, (True, ""))
    if not ci_agrees:
        finding.verdict = "inconclusive"
        finding.reason = f"{what}, but the IQM CI spans the floor {floor:.3g}"
    return finding


def _count_verdict(support: int, need: int, total: int, shows: str, rule: str, values, ci) -> Finding:
    if total < need:
        verdict, reason = "inconclusive", f"only {total} seeds; the claim needs {need}"
    elif support >= need:
        verdict, reason = "reproduced", f"{support}/{total} seeds show it (needs {need})"
    elif support == 0:
        verdict, reason = "contradicted", f"no seed of {total} shows it"
    else:
        verdict = "inconclusive"
        reason = f"the seeds disagree: {support}/{total} show it, the claim needs {need}"
    return Finding(verdict, shows, reason, rule, values, tuple(ci))


def _threshold(claim: Claim, a: analysis.Analysis, env: str) -> float | None:
    """The claim's threshold, else the report's: the GRP threshold, or a share of the optimal return."""
    measure = claim.measure
    if claim.threshold is not None:
        return claim.threshold
    if measure == "grp":
        thr = a.grp_threshold.get(env)
        return thr[0] if thr else None
    opt = a.optimal.get(env, {}).get("return")
    return a.params.reach_fraction * opt if opt is not None and opt > 0 else None


def _improves(claim: Claim, a: analysis.Analysis) -> Finding:
    # the first configuration of each n (configs and groups are both in the runs' order)
    first = a.configs[a.configs["group"].isin(_groups(a, claim, claim.cell))].drop_duplicates("n")
    found = {int(c["n"]): a.dsmc.get(c["group"], {}).get(claim.measure) for _, c in first.iterrows()}
    curves = {n: found[n] for n in sorted(found) if found[n] is not None and claim.axis in found[n].mean}
    if len(curves) < 2:
        return _not_run(f"two n of {_where(claim, claim.cell)}")
    ns = sorted(curves)
    tie = a.params.tie(claim.measure)
    pairs = [
        (hi, lo, analysis.compare(curves[hi].mean[claim.axis], curves[lo].mean[claim.axis], tie))
        for lo, hi in zip(ns, ns[1:])
    ]
    need = _STRENGTH[claim.argument]
    met = [_STRENGTH[c.verdict] >= need for _, _, c in pairs]
    shows = "; ".join(f"n={hi} vs n={lo}: {c.verdict} ({c.at_end} at end)" for hi, lo, c in pairs)
    shows += f" (seed means of the {_measure(claim.measure)} checkpoints, by {claim.axis})"
    rule = (
        f"improves_with_n: {claim.argument}: each n against the n before it (thesis §6.3, equal within "
        f"{tie:g}); reproduced if every pair is at least {claim.argument}, contradicted if none is"
    )
    if all(met):
        return Finding("reproduced", shows, f"every pair is at least {claim.argument}", rule)
    if not any(met):
        return Finding("contradicted", shows, f"no pair is {claim.argument}", rule)
    return Finding(
        "inconclusive", shows, f"the pairs disagree: {sum(met)}/{len(met)} are {claim.argument}", rule
    )


def _time_to(seed: pd.DataFrame, thr: float) -> float:
    t = analysis.first_reach(seed["wall_time"], seed["value"], thr)
    return math.inf if t is None else t


def _versus(
    claim: Claim, a: analysis.Analysis, mine: list[pd.DataFrame], theirs: list[pd.DataFrame], env: str
) -> Finding:
    p, m = a.params, claim.measure
    other = cell_label(claim.argument)
    if claim.outcome == "better_than":
        x, y = scores(mine), scores(theirs)
        what = f"final {_measure(m)} at H = {a.horizon.get(env)}"
        shows = f"{what}: {_fmt(x)} vs {other}: {_fmt(y)}"
        score_x, score_y = x, y
    else:
        thr = _threshold(claim, a, env)
        if thr is None:
            return _no_threshold()
        x = np.array([_time_to(s, thr) for s in mine])
        y = np.array([_time_to(s, thr) for s in theirs])
        if np.isinf(x).all() and np.isinf(y).all():
            shows = f"no seed of either reaches {thr:.3g}"
            return Finding("inconclusive", shows, "neither reaches the threshold", "")
        shows = f"seconds to {m} ≥ {thr:.3g} per seed: {_fmt(x, 0)} vs {other}: {_fmt(y, 0)}"
        never = 1.0 + float(np.nanmax(np.where(np.isinf(np.r_[x, y]), np.nan, np.r_[x, y])))
        score_x, score_y = -np.where(np.isinf(x), never, x), -np.where(np.isinf(y), never, y)
    prob, lo, hi = poi_bootstrap(score_x, score_y, p.bootstrap_reps, p.bootstrap_seed)
    shows += f"; P(this > {other}) = {prob:.2f} [{lo:.2f}, {hi:.2f}]"
    rule = f"{claim.outcome}: probability of improvement with its 95 % bootstrap CI; reproduced if the CI lies above ½, contradicted if at or below ½"
    if lo > 0.5:
        return Finding("reproduced", shows, "the CI lies above ½", rule, list(x))
    if hi <= 0.5:
        return Finding("contradicted", shows, "the CI lies at or below ½", rule, list(x))
    return Finding("inconclusive", shows, f"the CI [{lo:.2f}, {hi:.2f}] spans ½", rule, list(x))


def evaluate_one(a: analysis.Analysis, claim: Claim) -> Finding:
    if claim.outcome == "improves_with_n":
        return _improves(claim, a)
    groups, problem = _single(a, claim, claim.cell)
    if problem is not None:
        return problem
    env = str(a.configs.loc[a.configs["group"] == groups[0], "env"].iloc[0])
    mine = _seeds(a, groups, claim.measure)
    if claim.outcome in ("better_than", "faster_than"):
        others, problem = _single(a, claim, claim.argument)
        if problem is not None:
            return problem
        return _versus(claim, a, mine, _seeds(a, others, claim.measure), env)
    return _per_seed(claim, a, env, mine)


COLUMNS = ["id", "source", "says", "setting", "preset", "cell", "expect", "measure", "verdict", "reason"]
COLUMNS += ["shows", "rule", "seed_values", "iqm", "iqm_low", "iqm_high"]


def evaluate(a: analysis.Analysis, claims: list[Claim]) -> pd.DataFrame:
    """One row per claim: what the thesis says, what the runs show, the verdict and its rule."""
    rows = []
    for c in claims:
        f = evaluate_one(a, c)
        other = c.argument if c.outcome == "improves_with_n" or c.argument is None else cell_label(c.argument)
        expect = c.outcome + ("" if other is None else f": {other}")
        expect += f" ({c.seeds} seeds)" if c.seeds is not None else ""
        rows.append(
            [c.id, c.source, c.says, c.setting, c.preset or "", cell_label(c.cell), expect, c.measure]
            + [f.verdict, f.reason, f.shows, f.rule, _fmt(f.seed_values, 4), *f.iqm]
        )
    return pd.DataFrame(rows, columns=COLUMNS)
