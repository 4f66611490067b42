"""The report's tables: CSV (every number), Markdown and LaTeX (booktabs ``tabular``
fragments to ``\\input``); ``runs`` and ``skipped`` are CSV and Markdown only."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..atomic import atomic_write_text
from .analysis import Analysis, envs, tail_share
from .order import TIMER_SECTIONS, ordered_configs
from .seedstats import note as stats_note
from .seedstats import scores


@dataclasses.dataclass
class Table:
    """A table in its three forms; ``data`` is what goes to CSV, ``display`` to MD/LaTeX."""

    name: str
    title: str
    data: pd.DataFrame
    display: pd.DataFrame
    note: str = ""
    latex: bool = True

    @property
    def files(self) -> list[str]:
        exts = ["csv", "md"] + (["tex"] if self.latex else [])
        return [f"tables/{self.name}.{e}" for e in exts]

    def markdown(self, level: str = "###") -> str:
        """The title as a heading of ``level``, the table and the note."""
        note = f"\n{self.note}\n" if self.note else ""
        return f"{level} {self.title}\n\n{to_markdown(self.display)}{note}"


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _num(v: Any, digits: int = 3) -> str:
    if _missing(v):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) >= 100):
        return f"{int(v)}"
    return f"{v:.{digits}f}"


def _yes(v: Any) -> str:
    return "—" if _missing(v) else "yes" if bool(v) else "no"


def _yes_from(row: pd.Series, key: str) -> str:
    """ "yes (from episode x)" / "no" / "—"."""
    text, start = _yes(row.get(key)), row.get(f"{key}_from_episode")
    return f"{text} (from {_num(start, 0)})" if text == "yes" and not _missing(start) else text


def _ci(row: pd.Series, key: str, digits: int) -> str:
    v, lo, hi = row.get(key), row.get(f"{key}_low"), row.get(f"{key}_high")
    if _missing(v):
        return "—"
    if lo is None or hi is None or math.isnan(lo) or math.isnan(hi) or lo == hi == v:
        return _num(v, digits)  # no interval, or an exact value
    return _interval(v, lo, hi, digits)


def _interval(v: float, lo: float, hi: float, digits: int = 3) -> str:
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _share(v: Any, lowest: Any) -> str:
    return "—" if _missing(v) else f"{v:.0%} (min {lowest:.0%})"


def _with_keys(a: Analysis, df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with the configurations' --group-by columns."""
    if df.empty:
        return df
    return df.merge(a.configs[["group"] + [f"by:{k}" for k in a.rs.group_by]], on="group", how="left")


def _keys(row: pd.Series, extra: Sequence[str]) -> dict[str, Any]:
    out = {"env": row["env"], "agent": row["agent"], "exploration": row["exploration"], "n": int(row["n"])}
    return out | {k: row.get(f"by:{k}", "") for k in extra}


def learning_table(a: Analysis) -> Table:
    k = a.params.stable_last_k
    rows = [
        {
            **_keys(r, a.rs.group_by),
            "seeds": int(r["seeds"]),
            "episodes": _num(r["episodes"], 0),
            "time [s]": _num(r["wall_time"], 1),
            "learned (training)": _yes(r.get("learned")),
            "from episode": _num(r.get("learned_from_episode"), 0),
            "seeds learned": f"{int(r.get('seeds_learned', 0))}/{int(r['seeds'])}",
            "better than random (training)": _yes_from(r, "better_than_random"),
            "final SMA": _num(r.get("final_sma"), 1),
            "best SMA": _num(r.get("best_sma"), 1),
            "episodes to thr.": _num(r.get("episodes_to_threshold"), 0),
            "seconds to thr.": _num(r.get("seconds_to_threshold"), 1),
            "DSMC H": a.horizon.get(r["env"], "—"),
            "learned (DSMC return)": _yes(r.get("dsmc_return_learned")),
            "learned (DSMC GRP)": _yes(r.get("dsmc_grp_learned")),
            "better than random (DSMC return)": _yes_from(r, "dsmc_return_better_than_random"),
            "better than random (DSMC GRP)": _yes_from(r, "dsmc_grp_better_than_random"),
            "GRP thr.: episodes (mean)": _num(r.get("dsmc_grp_episodes_to_threshold"), 0),
            "GRP thr.: episodes (all seeds)": _num(r.get("dsmc_grp_episodes_to_threshold_all_seeds"), 0),
            "GRP thr.: seconds (mean)": _num(r.get("dsmc_grp_seconds_to_threshold"), 1),
            f"stable: last {k} ≥ GRP thr.": _share(
                r.get("dsmc_grp_stable_share"), r.get("dsmc_grp_stable_share_min_seed")
            ),
        }
        for _, r in _with_keys(a, a.learning).iterrows()
    ]
    note = (
        "learned?, better than random (— : no method=random rows in dsmc.csv), the thresholds (thr.) and "
        "stable: see Parameters and definitions; verdicts are read from the data, never from the LOESS "
        "line. GRP thr.: the first checkpoint at which the seed mean (mean) or every seed (all seeds) "
        "reaches the threshold; stable: mean over seeds (lowest seed). Seconds are on the wall-time mean "
        "over seeds, which covers the time range every seed has (— : not reached there). DSMC columns are "
        "within the horizon DSMC H (decisions)."
    )
    return Table("learning", "Learning: learned?, thresholds", a.learning, pd.DataFrame(rows), note)


def summary_table(a: Analysis) -> Table:
    """One row per (env, configuration): what a reader wants first."""
    iqm = a.seedstats.iqm if a.seedstats is not None else pd.DataFrame()
    final = {(q["env"], q["variant"]): q for _, q in iqm.iterrows() if q["budget"] == "final"}
    normalised = dict(zip(a.dsmc_table.get("group", []), a.dsmc_table.get("final_grp_normalised", [])))
    rows, data = [], []
    for _, r in a.learning.iterrows():
        q = final.get((r["env"], r["variant"]))
        learned = r.get("dsmc_grp_seeds_above_random")
        norm = normalised.get(r["group"])
        item = {
            "env": r["env"],
            "configuration": r["variant"],
            "seeds": int(r["seeds"]),
            "learned_seeds": None if _missing(learned) else int(learned),
            "final_grp_iqm": None if q is None else q["iqm"],
            "final_grp_iqm_low": None if q is None else q["iqm_low"],
            "final_grp_iqm_high": None if q is None else q["iqm_high"],
            "final_grp_random_to_optimal": norm,
            "episodes_to_grp_threshold": r.get("dsmc_grp_episodes_to_threshold"),
        }
        data.append(item)
        rows.append(
            {
                "env": r["env"],
                "configuration": r["variant"],
                "learned? (seeds)": "—" if _missing(learned) else f"{int(learned)}/{int(r['seeds'])}",
                "final GRP, IQM [95 % CI]": "—"
                if q is None
                else _interval(q["iqm"], q["iqm_low"], q["iqm_high"], 2),
                "random → optimal": _num(norm, 2),
                "episodes to GRP thr.": _num(item["episodes_to_grp_threshold"], 0),
            }
        )
    note = (
        "learned? = the seeds whose own DSMC GRP checkpoints are better than random; final GRP = each "
        "seed's last checkpoint (exact where evaluated), IQM over seeds [95 % CI]; random → optimal: of the "
        "final seed mean; episodes to GRP thr. = the first checkpoint whose seed mean reaches the GRP "
        "threshold. Definitions and horizons H: Parameters and definitions."
    )
    return Table("summary", "Summary", pd.DataFrame(data), pd.DataFrame(rows), note)


def claims_table(found: pd.DataFrame, file: str) -> Table:
    """The claims' verdicts (claims.evaluate) for the top of the report: the claims these runs
    decide first, in the file's order, then those they do not (not run)."""
    found = found.sort_values("verdict", key=lambda v: v.eq("not run"), kind="stable").reset_index(drop=True)
    rows = [
        {
            "claim": f"{r['id']} ({r['source'].rsplit(', ', 1)[-1]})",
            "the thesis says": f"“{r['says']}” → {r['expect']}"
            + (f"; {r['setting']}" if r["setting"] else ""),
            "these runs show": r["shows"],
            "verdict": r["verdict"],
            "why": r["reason"],
        }
        for _, r in found.iterrows()
    ]
    counts = found["verdict"].value_counts()
    tally = ", ".join(
        f"{counts[v]} {v}" for v in ("reproduced", "contradicted", "inconclusive", "not run") if v in counts
    )
    note = (
        f"Claims file {file} ({tally}); sources: {', '.join(dict.fromkeys(s.rsplit(', ', 1)[0] for s in found['source']))}. "
        "The rule that decided each verdict is in claims.csv (column rule); the rules are listed in "
        "docs/results.md."
    )
    return Table("claims", "Claims", found, pd.DataFrame(rows), note, latex=False)


def dsmc_table(a: Analysis) -> Table:
    rows = [
        {
            **_keys(r, a.rs.group_by),
            "H": r["horizon"],
            "method": r["method"],
            "checkpoints": int(r["checkpoints"]),
            "final GRP [CI]": _ci(r, "final_grp", 3),
            "best GRP [CI]": _ci(r, "best_grp", 3),
            "best at ep.": _num(r.get("best_grp_episode"), 0),
            "GRP / optimal": _num(r.get("final_grp_ratio"), 3),
            "random GRP": _num(r.get("random_grp"), 4),
            "GRP better than random": _yes(r.get("final_grp_better_than_random")),
            "GRP (random 0, optimal 1)": _num(r.get("final_grp_normalised"), 3),
            "final return [CI]": _ci(r, "final_return", 1),
            "best return [CI]": _ci(r, "best_return", 1),
            "return / optimal": _num(r.get("final_return_ratio"), 3),
            "random return": _num(r.get("random_return"), 2),
            "return better than random": _yes(r.get("final_return_better_than_random")),
            "optimal GRP": _num(r.get("optimal_grp"), 4),
            "optimal return": _num(r.get("optimal_return"), 2),
        }
        for _, r in _with_keys(a, a.dsmc_table).iterrows()
    ]
    note = (
        "Final = the last checkpoint, best = the checkpoint with the highest mean; values are means over "
        "seeds and [CI] the mean of the seeds' interval bounds (Clopper–Pearson for GRP, Hoeffding for "
        "returns; zero width for exact evaluation), which holds for the seed mean with confidence at least "
        "1 − seeds·δ. Every number is within the horizon H (decisions) of its row; ratios are final / "
        "optimal; better than random = final > random + tie; (random 0, optimal 1) = random → optimal."
    )
    return Table("dsmc", "DSMC: final and best policies", a.dsmc_table, pd.DataFrame(rows), note)


_MEASURE_NAMES = {"train_return": "training return", "dsmc_return": "DSMC return", "dsmc_grp": "DSMC GRP"}


def improvement_table(a: Analysis) -> tuple[Table, Table]:
    imp = a.improvement
    rows = []
    groups = imp.groupby(["env", "agent", "exploration", "variant"], sort=False) if not imp.empty else []
    for _, f in groups:
        first = f.iloc[0]
        row = {k: first[k] for k in ("env", "agent", "exploration")} | {"n": int(first["n"]), "vs": "n = 1"}
        for _, r in f.iterrows():
            cell = r["verdict"]
            if cell in ("strict", "partial", "none") and r["at_end"] != "n/a":
                cell = f"{cell} ({r['at_end']} at end)"
            row[f"{_MEASURE_NAMES[r['measure']]}, {r['timescale']}"] = cell
        curves = dict.fromkeys(
            f"{_MEASURE_NAMES[m].split()[0]}: {c}" for m, c in zip(f["measure"], f["curve"])
        )
        row["curves compared"] = "; ".join(curves)
        rows.append(row)
    note = (
        "strict / partial / none: see n-step improvement in Parameters and definitions. Curves: the seed-"
        "mean training SMA and the seed means of the DSMC checkpoints (linear in between; improvement_detail.csv names the curve of every verdict); 'at end' "
        "compares the last common point."
    )
    summary = Table("improvement", "n-step improvement over n = 1", imp, pd.DataFrame(rows), note)
    detail = "One row per comparison: shares of the common range where the n-step curve is better/worse."
    return summary, Table("improvement_detail", "n-step comparisons in detail", imp, imp, detail, latex=False)


def seedstats_tables(a: Analysis) -> list[Table]:
    """rliable: IQM with stratified-bootstrap CIs, across envs, probability of improvement."""
    st = a.seedstats
    if st is None or st.iqm.empty:
        return []
    base = stats_note([int(v) for v in a.configs["seeds"]] if not a.configs.empty else [])
    rows = []
    for _, f in st.iqm.groupby(["env", "variant"], sort=False):
        row = {k: f.iloc[0][k] for k in ("env", "agent", "exploration")}
        row |= {"n": int(f.iloc[0]["n"]), "runs": int(f.iloc[0]["runs"])}
        row |= {
            f"IQM GRP, {r['budget']}": _interval(r["iqm"], r["iqm_low"], r["iqm_high"])
            for _, r in f.iterrows()
        }
        rows.append(row)
    title = "IQM of the DSMC GRP over seeds (rliable), final and at budgets"
    out = [Table("seedstats_iqm", title, st.iqm, pd.DataFrame(rows), base)]

    def interval_table(name: str, title: str, data: pd.DataFrame, shown: dict, interval: tuple, note: str):
        """``data``'s ``shown`` columns, renamed, and ``interval[0]``: point [low, high] of the others."""
        if not data.empty:
            disp = data[list(shown)].rename(columns=shown)
            disp[interval[0]] = [_interval(*x) for x in zip(*(data[c] for c in interval[1:]), strict=True)]
            out.append(Table(name, title, data, disp, note))

    interval_table(
        "seedstats_overall",
        "IQM across envs (final GRP as a share of the optimal GRP)",
        st.overall,
        {"variant": "configuration", "envs": "envs", "runs": "runs per env"},
        ("IQM of GRP / optimal [CI]", "iqm_normalised", "iqm_low", "iqm_high"),
        "Across envs: runs × envs, the runs of each env resampled separately (stratified).",
    )
    interval_table(
        "seedstats_poi",
        "Probability of improvement (rliable), final GRP",
        st.poi,
        {"env": "env", "x": "X", "y": "Y"},
        ("P(X > Y) [CI]", "p_x_better", "p_low", "p_high"),
        "P(X > Y) = the chance that a random run of X has a higher final GRP than a random run "
        "of Y (ties count ½); 0.5 = no difference; an interval containing 0.5 shows none.",
    )
    return out


def timers_table(a: Analysis) -> Table:
    t = a.timers
    present = [s for s in TIMER_SECTIONS if not t.empty and t[f"{s}_ms"].notna().any()]
    rows = []
    for _, r in _with_keys(a, t).iterrows():
        row = {**_keys(r, a.rs.group_by), "seeds": int(r["seeds"])}
        row |= {f"{s} [ms]": _num(r[f"{s}_ms"], 3) for s in present}
        row |= {
            "cache hit rate": _num(r["cache_hit_rate"], 3),
            "implementation": r.get("implementation", "—"),
        }
        rows.append(row)
    note = (
        "Means over seeds of each run's mean time per call (timers.json), in milliseconds; cache hit "
        "rate: the share of value-cache look-ups that hit (— : the agent has no cache); implementation: "
        "what ran each part (summary.json; several entries: the seeds differ; compare only cells that "
        "ran on the same implementation)."
    )
    return Table("timers", "Timers", a.timers, pd.DataFrame(rows), note)


_RUN_COLUMNS = "run env agent exploration n seed status episodes wall_time dsmc_checkpoints cpu".split()


def runs_tables(a: Analysis) -> tuple[Table, Table]:
    r = a.rs.runs
    data = r[_RUN_COLUMNS].copy() if not r.empty else pd.DataFrame(columns=_RUN_COLUMNS)
    disp = data.assign(wall_time=data["wall_time"].map(lambda v: _num(v, 1)))
    skipped = pd.DataFrame([dataclasses.asdict(s) for s in a.rs.skipped], columns=["path", "reason"])
    return (
        Table("runs", "Runs included", data, disp, latex=False),
        Table("skipped", "Runs skipped", skipped, skipped, latex=False),
    )


def _plain(v: Any) -> str:
    if _missing(v):
        return "—"
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table (pipes in cells escaped)."""
    if df.empty:
        return "_(none)_\n"

    def line(cells: Sequence[Any]) -> str:
        return "| " + " | ".join(_plain(v).replace("|", "\\|").replace("\n", " ") for v in cells) + " |"

    lines = [line([str(c) for c in df.columns]), "|" + "|".join("---" for _ in df.columns) + "|"]
    return "\n".join(lines + [line(row) for row in df.itertuples(index=False)]) + "\n"


_LATEX_ESCAPES = str.maketrans(
    {"\\": r"\textbackslash{}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
    | {ch: "\\" + ch for ch in "&%$#_{}"}
    | {"—": "--", "·": r"$\cdot$", "−": "-"}
)


def latex_escape(text: str) -> str:
    return text.translate(_LATEX_ESCAPES)


def _numeric(v: Any) -> bool:
    if isinstance(v, int | float):
        return True
    try:
        float(str(v).split(" ")[0].replace("—", "nan"))
        return True
    except ValueError:
        return False


def to_latex(df: pd.DataFrame, caption: str = "") -> str:
    """A booktabs ``tabular`` fragment; numbers right-aligned, text left-aligned."""
    if df.empty:
        return f"% {caption}: no rows\n"
    align = "".join("r" if all(map(_numeric, df[c])) else "l" for c in df.columns)
    lines = [
        f"% {latex_escape(caption)} (generated by dbql report; needs \\usepackage{{booktabs}})",
        f"\\begin{{tabular}}{{{align}}}",
        "\\toprule",
        " & ".join(latex_escape(str(c)) for c in df.columns) + r" \\",
        "\\midrule",
    ]
    lines += [" & ".join(latex_escape(_plain(v)) for v in row) + r" \\" for row in df.itertuples(index=False)]
    return "\n".join([*lines, "\\bottomrule", "\\end{tabular}"]) + "\n"


def write_tables(tables: Sequence[Table], out: Path) -> None:
    """``out/<name>.csv``, ``.md`` (title, table, note) and ``.tex`` for every table."""
    out.mkdir(parents=True, exist_ok=True)
    for t in tables:
        atomic_write_text(out / f"{t.name}.csv", t.data.to_csv(index=False))
        atomic_write_text(out / f"{t.name}.md", t.markdown())
        if t.latex:
            atomic_write_text(out / f"{t.name}.tex", to_latex(t.display, t.title))


#: the share of a seed's checkpoints, counted from its end, that the stability table reads
LAST_SHARE = 0.2


def stability_table(a: Analysis) -> Table:
    """Per (env, configuration): each seed's final GRP and the share of its last 20 % of
    checkpoints at or above the GRP threshold: does a learned policy stay, or come and go?"""
    rows, data = [], []
    for c in (c for env in envs(a) for c in ordered_configs(a.configs[a.configs["env"] == env])):
        cur, thr = a.dsmc.get(c["group"], {}).get("grp"), a.grp_threshold.get(c["env"])
        if cur is None or not cur.seeds:
            continue
        seeds = [cur.seeds[s] for s in sorted(cur.seeds)]
        finals = scores(seeds)
        shares = [
            tail_share(s, thr[0], max(1, math.ceil(LAST_SHARE * len(s)))) if thr else math.nan for s in seeds
        ]
        data.append(
            {"env": c["env"], "configuration": c["variant"], "seeds": ",".join(map(str, sorted(cur.seeds)))}
            | {"final_grp": finals.tolist(), "stable_share": shares, "threshold": thr[0] if thr else None}
        )
        rows.append(
            {
                "env": c["env"],
                "configuration": c["variant"],
                "final GRP per seed": " / ".join(_num(v, 3) for v in finals),
                f"share ≥ thr., last {LAST_SHARE:.0%}": " / ".join(_num(v, 2) for v in shares),
                "mean share": _num(float(np.mean(shares)), 2),
            }
        )
    note = (
        f"Per seed (in seed order): the final checkpoint's GRP and the share of its last {LAST_SHARE:.0%} "
        "of checkpoints whose GRP is at or above the GRP threshold (Parameters and definitions); a "
        "policy that comes and goes has a high best GRP but a low share."
    )
    return Table(
        "stability", "Stability of the learned policies", pd.DataFrame(data), pd.DataFrame(rows), note
    )


def build_tables(a: Analysis) -> list[Table]:
    return [
        summary_table(a),
        learning_table(a),
        stability_table(a),
        dsmc_table(a),
        *improvement_table(a),
        *seedstats_tables(a),
        timers_table(a),
        *runs_tables(a),
    ]
