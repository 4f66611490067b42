"""The report's tables: CSV (all numbers, machine-readable), Markdown and LaTeX (formatted).

Tables (one row per env · agent · exploration · n, or per n > 1 for ``improvement``):

- ``learning`` — learned? (training SMA and DSMC), from which episode, seeds that learned,
  final/best SMA, episodes and seconds to reach the threshold;
- ``dsmc`` — final and best DSMC GRP and expected return with intervals, their ratio to
  the optimal value, horizon and method;
- ``improvement`` — strict / partial / none for each n > 1 against n = 1, per measure and
  timescale (``improvement_detail.csv`` has the shares and ranges behind each verdict);
- ``seedstats_iqm`` / ``seedstats_overall`` / ``seedstats_poi`` — rliable: IQM of the GRP
  with stratified-bootstrap CIs (per env and configuration, final and at budgets; across
  envs), and the probability of improvement between configurations;
- ``timers`` — mean section times in ms and the cache hit rate;
- ``runs`` / ``skipped`` — the runs included and skipped (CSV and Markdown only).

LaTeX tables are ``tabular`` fragments in booktabs style (``\\usepackage{booktabs}``), to
``\\input`` into a paper.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ..atomic import atomic_write_text
from .analysis import Analysis
from .order import TIMER_SECTIONS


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


def _num(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int) or (isinstance(v, float) and v.is_integer() and abs(v) >= 100):
        return f"{int(v)}"
    return f"{v:.{digits}f}"


def _yes(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return "yes" if bool(v) else "no"


def _yes_from(row: pd.Series, key: str) -> str:
    """ "yes (from episode x)" / "no" / "—"."""
    text = _yes(row.get(key))
    start = row.get(f"{key}_from_episode")
    if text == "yes" and start is not None and not (isinstance(start, float) and math.isnan(start)):
        text += f" (from {_num(start, 0)})"
    return text


def _ci(row: pd.Series, key: str, digits: int) -> str:
    v = row.get(key)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    lo, hi = row.get(f"{key}_low"), row.get(f"{key}_high")
    if lo is None or hi is None or math.isnan(lo) or math.isnan(hi) or lo == hi == v:
        return _num(v, digits)  # no interval, or an exact value
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _keys(row: pd.Series, extra: Sequence[str]) -> dict[str, Any]:
    out = {"env": row["env"], "agent": row["agent"], "exploration": row["exploration"], "n": int(row["n"])}
    for k in extra:
        out[k] = row.get(f"by:{k}", "")
    return out


def learning_table(a: Analysis) -> Table:
    df = a.learning.merge(a.configs[["group"] + [f"by:{k}" for k in a.rs.group_by]], on="group", how="left")
    rows = []
    for _, r in df.iterrows():
        rows.append(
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
                f"stable: last {a.params.stable_last_k} ≥ GRP thr.": _share(
                    r.get("dsmc_grp_stable_share"), r.get("dsmc_grp_stable_share_min_seed")
                ),
            }
        )
    p = a.params
    thr = "; ".join(
        f"{env}: training return {_num(v, 1)}" for env, v in a.train_threshold.items() if v is not None
    )
    grp = "; ".join(f"{env}: GRP {t[0]:.3g} ({t[1]})" for env, t in a.grp_threshold.items() if t is not None)
    rnd = "; ".join(
        f"{env}: GRP {v['grp']:.4g}, return {v['return']:.4g}" for env, v in a.random.items() if v
    )
    note = (
        f"Every verdict is read from the data: the seed-mean training SMA and the seed means of the DSMC "
        f"checkpoints — never from the LOESS line. Learned (thesis §6.2) = the curve stays above "
        f"{p.learned_threshold:g} from some point to the end, on at least the last {p.learned_min_tail:.0%} of "
        f"its range. Better than random = the same with the uniform random policy's value (within the same "
        f"horizon; training: within the step limit T) plus the tie tolerance ({p.tie_grp:g} GRP, "
        f"{p.tie_return:g} return) as the bar"
        + (f" (random policy: {rnd})" if rnd else " (— : no method=random rows in dsmc.csv)")
        + f". GRP thr.: the first checkpoint at which the seed mean (mean) or every seed (all seeds) reaches "
        f"the threshold. Stable = the share of each seed's last {p.stable_last_k} checkpoints at or above the "
        "GRP threshold: mean over seeds (lowest seed). Thresholds (thr.): "
        f"{thr or 'none (no configuration learned)'}"
        + (f"; {grp}" if grp else "")
        + f". Training threshold = {p.reach_fraction:.0%} of the best seed-mean SMA of the env; seconds are "
        "on the wall-time mean over seeds, which covers the time range every seed has (— : not reached "
        "there). DSMC columns are within the horizon DSMC H (decisions)."
    )
    return Table("learning", "Learning: learned?, thresholds", _clean(a.learning), pd.DataFrame(rows), note)


def _share(v: Any, lowest: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.0%} (min {lowest:.0%})"


def dsmc_table(a: Analysis) -> Table:
    data = a.dsmc_table
    rows = []
    if not data.empty:
        data = data.merge(a.configs[["group"] + [f"by:{k}" for k in a.rs.group_by]], on="group", how="left")
    for _, r in data.iterrows():
        rows.append(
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
        )
    note = (
        "Final = the last checkpoint, best = the checkpoint with the highest mean; values are means over "
        "seeds and [CI] the mean of the seeds' interval bounds (Clopper–Pearson for GRP, Hoeffding for "
        "returns; zero width for exact evaluation), which holds for the seed mean with confidence at least "
        "1 − seeds·δ. Every number is within the horizon H (decisions) of its row; ratios are final / "
        "optimal within the same H; random = the uniform random policy over the available actions (exact); "
        "better than random = final > random + tie; (random 0, optimal 1) = (final − random) / (optimal − "
        "random), the share of the way from the floor to the ceiling."
    )
    return Table("dsmc", "DSMC: final and best policies", _clean(a.dsmc_table), pd.DataFrame(rows), note)


_MEASURE_NAMES = {"train_return": "training return", "dsmc_return": "DSMC return", "dsmc_grp": "DSMC GRP"}
_AXIS_NAMES = {"episodes": "episodes", "time": "time"}


def improvement_table(a: Analysis) -> tuple[Table, Table]:
    imp = a.improvement
    rows = []
    if not imp.empty:
        for _, f in imp.groupby(["env", "agent", "exploration", "variant"], sort=False):
            first = f.iloc[0]
            row = {
                "env": first["env"],
                "agent": first["agent"],
                "exploration": first["exploration"],
                "n": int(first["n"]),
                "vs": "n = 1",
            }
            for _, r in f.iterrows():
                cell = r["verdict"]
                if cell in ("strict", "partial", "none") and r["at_end"] != "n/a":
                    cell = f"{cell} ({r['at_end']} at end)"
                row[f"{_MEASURE_NAMES[r['measure']]}, {_AXIS_NAMES[r['timescale']]}"] = cell
            curves = dict.fromkeys(
                f"{_MEASURE_NAMES[m].split()[0]}: {c}" for m, c in zip(f["measure"], f["curve"])
            )
            row["curves compared"] = "; ".join(curves)
            rows.append(row)
    p = a.params
    note = (
        "Thesis §6.3: strict = the n-step curve is higher at every point until the curves converge "
        "(a final stretch where they are equal), partial = higher on some section of at least "
        f"{p.min_section:.0%} of the common range but not strictly, none = otherwise. Curves: seed means of "
        "the training SMA and the seed means of the DSMC checkpoints (linear in between; never the LOESS "
        "line, which may drop a phase) — improvement_detail.csv names the curve of every verdict; equal = within "
        f"{p.tie_return:g} (returns) or {p.tie_grp:g} (GRP). 'at end' compares the last common point."
    )
    summary = Table("improvement", "n-step improvement over n = 1", _clean(imp), pd.DataFrame(rows), note)
    detail = Table(
        "improvement_detail",
        "n-step comparisons in detail",
        _clean(imp),
        _clean(imp),
        "One row per comparison: shares of the common range where the n-step curve is better/worse.",
        latex=False,
    )
    return summary, detail


def seedstats_tables(a: Analysis) -> list[Table]:
    """rliable: IQM with stratified-bootstrap CIs, across envs, probability of improvement."""
    from .seedstats import note as stats_note

    st = a.seedstats
    if st is None or st.iqm.empty:
        return []
    seeds = [int(v) for v in a.configs["seeds"]] if not a.configs.empty else []
    base = stats_note(st, seeds)

    def ci(v, lo, hi):
        return f"{v:.3f} [{lo:.3f}, {hi:.3f}]"

    rows = []
    for (env, _variant), f in st.iqm.groupby(["env", "variant"], sort=False):
        first = f.iloc[0]
        row = {"env": env, "agent": first["agent"], "exploration": first["exploration"], "n": int(first["n"]),
               "runs": int(first["runs"])}  # fmt: skip
        for _, r in f.iterrows():
            row[f"IQM GRP, {r['budget']}"] = ci(r["iqm"], r["iqm_low"], r["iqm_high"])
        rows.append(row)
    iqm = Table(
        "seedstats_iqm",
        "IQM of the DSMC GRP over seeds (rliable), final and at budgets",
        st.iqm,
        pd.DataFrame(rows),
        base + " Budgets: shares of the episodes every configuration of the env reached.",
    )
    out = [iqm]
    if not st.overall.empty:
        disp = pd.DataFrame(
            {
                "configuration": st.overall["variant"],
                "envs": st.overall["envs"],
                "runs per env": st.overall["runs"],
                "IQM of GRP / optimal [CI]": [
                    ci(v, lo, hi)
                    for v, lo, hi in zip(
                        st.overall["iqm_normalised"], st.overall["iqm_low"], st.overall["iqm_high"]
                    )
                ],
            }
        )
        out.append(
            Table(
                "seedstats_overall",
                "IQM across envs (final GRP as a share of the optimal GRP)",
                st.overall,
                disp,
                base + " Across envs: runs × envs, the runs of each env resampled separately (stratified).",
            )
        )
    if not st.poi.empty:
        disp = pd.DataFrame(
            {
                "env": st.poi["env"],
                "X": st.poi["x"],
                "Y": st.poi["y"],
                "P(X > Y) [CI]": [
                    ci(v, lo, hi)
                    for v, lo, hi in zip(st.poi["p_x_better"], st.poi["p_low"], st.poi["p_high"])
                ],
            }
        )
        out.append(
            Table(
                "seedstats_poi",
                "Probability of improvement (rliable), final GRP",
                st.poi,
                disp,
                base
                + " P(X > Y) = the chance that a random run of X has a higher final GRP than a random run "
                "of Y (ties count ½); 0.5 = no difference; an interval containing 0.5 shows none.",
            )
        )
    return out


def timers_table(a: Analysis) -> Table:
    t = a.timers
    rows = []
    present = [s for s in TIMER_SECTIONS if not t.empty and t[f"{s}_ms"].notna().any()]
    if not t.empty:
        t = t.merge(a.configs[["group"] + [f"by:{k}" for k in a.rs.group_by]], on="group", how="left")
    for _, r in t.iterrows():
        row = {**_keys(r, a.rs.group_by), "seeds": int(r["seeds"])}
        for s in present:
            row[f"{s} [ms]"] = _num(r[f"{s}_ms"], 3)
        row["cache hit rate"] = _num(r["cache_hit_rate"], 3)
        row["implementation"] = r.get("implementation", "—")
        rows.append(row)
    note = (
        "Means over seeds of each run's mean time per call (timers.json), in milliseconds; cache hit "
        "rate: the share of value-cache look-ups that hit (— : the agent has no cache); implementation: "
        "what ran each part (summary.json; several entries: the seeds differ; compare only cells that "
        "ran on the same implementation)."
    )
    return Table("timers", "Timers", _clean(a.timers), pd.DataFrame(rows), note)


def runs_tables(a: Analysis) -> tuple[Table, Table]:
    r = a.rs.runs
    cols = [
        "run",
        "env",
        "agent",
        "exploration",
        "n",
        "seed",
        "status",
        "episodes",
        "wall_time",
        "dsmc_checkpoints",
    ]
    data = r[cols].copy() if not r.empty else pd.DataFrame(columns=cols)
    disp = data.copy()
    if not disp.empty:
        disp["wall_time"] = disp["wall_time"].map(lambda v: _num(v, 1))
    skipped = pd.DataFrame(
        [{"path": s.path, "reason": s.reason} for s in a.rs.skipped], columns=["path", "reason"]
    )
    return (
        Table("runs", "Runs included", data, disp, latex=False),
        Table("skipped", "Runs skipped", skipped, skipped, latex=False),
    )


def _clean(df: pd.DataFrame) -> pd.DataFrame:
    """Drop columns holding Python objects that do not belong in a CSV."""
    return df.drop(columns=[c for c in ("config", "seed_list") if c in df.columns], errors="ignore")


# ---------------------------------------------------------------------------- formats


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table (pipes in cells escaped)."""
    if df.empty:
        return "_(none)_\n"
    cols = [str(c) for c in df.columns]

    def cell(v: Any) -> str:
        return _plain(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(c) for c in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


_LATEX_ESCAPES = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "—": "--",
    "·": r"$\cdot$",
    "−": "-",
}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_ESCAPES.get(ch, ch) for ch in text)


def to_latex(df: pd.DataFrame, caption: str = "") -> str:
    """A booktabs ``tabular`` fragment; numbers right-aligned, text left-aligned."""
    if df.empty:
        return f"% {caption}: no rows\n"
    align = "".join("r" if _numeric_column(df[c]) else "l" for c in df.columns)
    out = [f"% {latex_escape(caption)} (generated by dbql report; needs \\usepackage{{booktabs}})"]
    out.append(f"\\begin{{tabular}}{{{align}}}")
    out.append("\\toprule")
    out.append(" & ".join(latex_escape(str(c)) for c in df.columns) + r" \\")
    out.append("\\midrule")
    for row in df.itertuples(index=False):
        out.append(" & ".join(latex_escape(_plain(v)) for v in row) + r" \\")
    out.append("\\bottomrule")
    out.append("\\end{tabular}")
    return "\n".join(out) + "\n"


def _numeric_column(s: pd.Series) -> bool:
    def ok(v: Any) -> bool:
        if isinstance(v, int | float):
            return True
        try:
            float(str(v).split(" ")[0].replace("—", "nan"))
            return True
        except ValueError:
            return False

    return len(s) > 0 and all(ok(v) for v in s)


def _plain(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def write_tables(tables: Sequence[Table], out: Path) -> None:
    """``out/<name>.csv``, ``.md`` (title, table, note) and ``.tex`` for every table."""
    out.mkdir(parents=True, exist_ok=True)
    for t in tables:
        atomic_write_text(out / f"{t.name}.csv", t.data.to_csv(index=False))
        md = f"### {t.title}\n\n{to_markdown(t.display)}"
        if t.note:
            md += f"\n{t.note}\n"
        atomic_write_text(out / f"{t.name}.md", md)
        if t.latex:
            atomic_write_text(out / f"{t.name}.tex", to_latex(t.display, t.title))


def build_tables(a: Analysis) -> list[Table]:
    imp, detail = improvement_table(a)
    runs, skipped = runs_tables(a)
    return [
        learning_table(a),
        dsmc_table(a),
        imp,
        detail,
        *seedstats_tables(a),
        timers_table(a),
        runs,
        skipped,
    ]
