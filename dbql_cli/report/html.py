"""``report.html`` (self-contained, images embedded) and ``report.md``: every figure and
table, the parameters and definitions, the runs included and skipped, and the command.
The HTML page checks its own images once loaded and records the result on ``<body>``
(``data-image-check="ok 12/12"``), which the headless-Chromium check reads."""

from __future__ import annotations

import base64
import dataclasses
import datetime as dt
import html
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from .. import __version__
from ..atomic import atomic_write_text
from .analysis import Analysis
from .figures import Figure
from .tables import Table, to_markdown


@dataclasses.dataclass(frozen=True)
class Context:
    """What the page says about how it was made."""

    command: str
    created: str = dataclasses.field(
        default_factory=lambda: dt.datetime.now().astimezone().isoformat(timespec="seconds")
    )
    version: str = __version__


def parameters(a: Analysis) -> list[tuple[str, str]]:
    """(name, value and meaning) of every fixed parameter and definition the report uses."""
    p = a.params
    train_thr = ", ".join(f"{e} {v:.1f}" for e, v in a.train_threshold.items() if v is not None)
    grp_thr = ", ".join(f"{e} {t[0]:.3g} = {t[1]}" for e, t in a.grp_threshold.items() if t is not None)
    rows = {
        "training smoothing": f"simple moving average over the previous k = {p.sma_window} returns "
        "(all available while fewer); thesis §6.1.2",
        "DSMC smoothing (display only)": f"LOESS (statsmodels lowess), frac = {p.loess_frac:.4g}, "
        f"it = {p.loess_it}, through the seed means of the checkpoints, clipped to the measure's range "
        "(GRP [0, 1], return [bad, goal reward]); fewer than 3 points are not smoothed. it = 0 (no "
        "robustifying iterations) because robust LOESS treats a phase that only part of the window "
        "shows as outliers and erases it (statsmodels' it = 3, frac = 2/3 drew 0, 0, 0, 1/3, 2/3, 1, … "
        "as 1 from the first checkpoint, and a final rise to 0.3 as 0); a small frac keeps a phase of a "
        "few checkpoints visible. No number of the report is read from this line; the seed means are "
        "drawn as points beside it",
        "verdicts": "learned?, better than random, thresholds, first-reached episodes/seconds, best values "
        "and the n-step comparison are read from the data: the seed-mean training SMA and the seed means "
        "of the DSMC checkpoints",
        "means over seeds": "by episode: at the episodes every seed has; by wall time: each seed's value "
        "of its last episode finished by t, on the time range all seeds cover; DSMC: checkpoints matched "
        "by episode (or by rank when seeds checkpoint at different episodes)",
        "learned?": f"the smoothed curve stays > {p.learned_threshold:g} from some point to the end, on at "
        f"least the last {p.learned_min_tail:.0%} of its range (thesis §6.2)",
        "threshold (training)": f"{p.reach_fraction:.0%} of the best seed-mean SMA of the env: "
        + (train_thr or "none"),
        "threshold (DSMC GRP)": grp_thr or "none",
        "n-step improvement": "thesis §6.3: strict = the n-step curve is higher at every point until the "
        "curves converge (a final stretch where they are equal), partial = higher on some section of at "
        f"least {p.min_section:.0%} of the common range but not strictly, none = otherwise; equal = within "
        f"{p.tie_return:g} (returns) or {p.tie_grp:g} (GRP)",
        "better than random": "the thesis's learned? test with the uniform random policy's value "
        "(method=random rows of dsmc.csv: exact, over the available actions; within the same horizon, "
        f"training: within the step limit T) + the tie tolerance ({p.tie_grp:g} GRP, {p.tie_return:g} "
        "return) as the bar, instead of 0",
        "random → optimal": "(final − random) / (optimal − random): the share of the way from the floor "
        "(the random policy) to the ceiling (the optimal value), within the same H",
        "stability": f"share of each seed's last k = {p.stable_last_k} checkpoints with GRP at or above the "
        "GRP threshold (mean over seeds, and the lowest seed)",
        "seed statistics (rliable)": "rliable (Agarwal et al., NeurIPS 2021): IQM = interquartile mean "
        "over runs (rliable.metrics.aggregate_iqm) with 95 % stratified-bootstrap percentile intervals, "
        f"{p.bootstrap_reps} resamples, seed {p.bootstrap_seed}; budgets "
        f"{', '.join(f'{b:.0%}' for b in p.budgets)} of the episodes every configuration of the env "
        "reached, and the final checkpoint; probability of improvement (Mann–Whitney) with an "
        "independent-samples bootstrap interval",
        "DSMC method": "exact evaluation when a run has it, else statistical (smc)",
    }
    for env in a.horizon:
        others = [h for h in a.horizons_present.get(env, []) if h != a.horizon[env]]
        opt = a.optimal.get(env)
        text = f"H = {a.horizon[env]} decisions"
        if opt:
            text += f"; optimal within H: GRP {opt['grp']:.4g}, return {opt['return']:.4g}"
        else:
            text += "; no optimal reference in dsmc.csv"
        rnd = a.random.get(env)
        if rnd:
            text += f"; uniform random policy within H: GRP {rnd['grp']:.4g}, return {rnd['return']:.4g}"
        if others:
            text += f" (also evaluated, not shown: H = {', '.join(others)}; choose with --horizon)"
        rows[f"DSMC horizon ({env})"] = text
    return list(rows.items())


_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:2rem auto;max-width:1200px;
 padding:0 1rem;color:#222;line-height:1.45}
h1{font-size:1.6rem}h2{border-bottom:1px solid #ddd;padding-bottom:.2rem;margin-top:2.2rem}
table{border-collapse:collapse;font-size:.82rem;margin:.6rem 0}
th,td{border:1px solid #ddd;padding:.25rem .5rem;text-align:left;vertical-align:top}
th{background:#f4f4f4}tr:nth-child(even) td{background:#fafafa}
.scroll{overflow-x:auto}.note{color:#555;font-size:.85rem;max-width:60rem}
figure{margin:1rem .5rem 1rem 0;display:inline-block;vertical-align:top;width:calc(50% - 1rem)}
figure.wide{width:100%}@media (max-width:900px){figure{width:100%}}
figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85rem;color:#444;max-width:44rem}
code{background:#f4f4f4;padding:0 .25rem;border-radius:3px}
.warn{color:#8a4b00}.files a{margin-right:.6rem}summary{cursor:pointer;color:#444}
"""

_CHECK_SCRIPT = """
<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute('data-image-check', (ok === imgs.length ? 'ok ' : 'broken ') + ok + '/' + imgs.length);
  // The claims and summary tables must fit the window without horizontal scrolling.
  var lead = Array.prototype.slice.call(document.querySelectorAll('.lead table'));
  var wide = lead.filter(function (t) { return t.scrollWidth > t.parentNode.clientWidth + 1; }).length;
  document.body.setAttribute('data-lead-fits', (wide ? 'no ' : 'yes ') + lead.length + ' tables at '
    + window.innerWidth + ' px');
});
</script>
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _html_table(df: pd.DataFrame, div: str = "scroll") -> str:
    if df.empty:
        return "<p><em>(none)</em></p>"
    head = "".join(f"<th>{_e(c)}</th>" for c in df.columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{_e('—' if pd.isna(v) else v)}</td>" for v in row) + "</tr>"
        for row in df.itertuples(index=False)
    )
    return f'<div class="{div}"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'


def _links(files: Sequence[str]) -> str:
    return '<p class="files">' + "".join(f'<a href="{_e(f)}">{_e(Path(f).name)}</a>' for f in files) + "</p>"


#: The tables a reader sees first, above the parameters; the wide ones follow, folded.
LEAD = ("claims", "summary")


class _Page:
    """What both pages show, in their order: the tables of the Tables section (the runs and
    skipped ones have sections of their own; the detail is linked from improvement), the
    figures with the env heading each starts, and the runs included and skipped."""

    def __init__(self, a: Analysis, figures: Sequence[Figure], tables: Sequence[Table]):
        rs = a.rs
        self.by_name = {t.name: t for t in tables}
        self.lead = [t for t in tables if t.name in LEAD]
        self.tables = [t for t in tables if t.name not in ("runs", "skipped", "improvement_detail", *LEAD)]
        starts = [i == 0 or f.env != figures[i - 1].env for i, f in enumerate(figures)]
        self.figures = [(f.env if start else None, f) for start, f in zip(starts, figures, strict=True)]
        self.runs = [self.by_name["runs"], self.by_name["skipped"]]
        self.parameters = pd.DataFrame(parameters(a), columns=["what", "value"])
        self.excluded = f"; {rs.excluded} excluded by --where" if rs.excluded else ""
        self.counts = f"{len(rs.runs)} runs in {len(a.configs)} configurations"


def write_html(
    a: Analysis, figures: Sequence[Figure], tables: Sequence[Table], out: Path, ctx: Context
) -> Path:
    """Write ``out/report.html`` with every PNG embedded as a data URI."""
    rs, page = a.rs, _Page(a, figures, tables)
    envs = a.configs["env"].nunique() if not a.configs.empty else 0
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>dbql report — {_e(', '.join(str(r) for r in rs.roots))}</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>dbql report</h1>",
        f"<p>Command: <code>{_e(ctx.command)}</code><br>Created {_e(ctx.created)} by dbql {_e(ctx.version)}. "
        f"Inputs: {', '.join(f'<code>{_e(r)}</code>' for r in rs.roots)}.</p>",
        f"<p>{page.counts} on {envs} env(s); {len(rs.skipped)} skipped{page.excluded}.</p>",
    ]

    def table(t: Table, level: str) -> list[str]:
        shown = _html_table(t.display, "scroll lead" if t.name in LEAD else "scroll")
        out = [f'<{level} id="table-{_e(t.name)}">{_e(t.title)}</{level}>', shown]
        out += [f'<p class="note">{_e(t.note)}</p>'] if t.note else []
        detail = page.by_name["improvement_detail"].files if t.name == "improvement" else []
        return [*out, _links(t.files + detail)]

    for t in page.lead:
        parts += table(t, "h2")
    parts += ["<h2>Parameters and definitions</h2>", _html_table(page.parameters)]
    notes = "".join(f"<li>{_e(n)}</li>" for n in rs.notes)
    parts += [f'<h2>Notes</h2><ul class="warn">{notes}</ul>'] if rs.notes else []
    parts.append(
        "<h2>Tables</h2><details><summary>All tables (wide; every number is in the CSV files)</summary>"
    )
    for t in page.tables:
        parts += table(t, "h3")
    parts += ["</details>", "<h2>Figures</h2>"]
    for env, f in page.figures:
        parts += [f"<h3>{_e(env)}</h3>"] if env is not None else []
        data = base64.b64encode((out / f.png).read_bytes()).decode("ascii")
        wide = ' class="wide"' if f.kind in ("timers", "diagnostics") else ""
        parts.append(
            f'<figure id="{_e(f.stem)}"{wide}><img src="data:image/png;base64,{data}" alt="{_e(f.title)}" '
            f'data-file="{_e(f.png)}"><figcaption><b>{_e(f.title)}.</b> {_e(f.caption)} '
            f'<span class="files"><a href="{_e(f.png)}">PNG</a>'
            + (f'<a href="{_e(f.pdf)}">PDF</a>' if f.pdf else "")
            + "</span>"
            "</figcaption></figure>"
        )
    for t in page.runs:
        parts += [f"<h2>{t.title} ({len(t.data)})</h2>", _html_table(t.display), _links(t.files)]
    path = out / "report.html"
    atomic_write_text(path, "\n".join([*parts, _CHECK_SCRIPT, "</body></html>"]))
    return path


def write_markdown(
    a: Analysis, figures: Sequence[Figure], tables: Sequence[Table], out: Path, ctx: Context
) -> Path:
    """Write ``out/report.md`` (figures referenced by relative path)."""
    rs, page = a.rs, _Page(a, figures, tables)
    lines = [
        "# dbql report",
        "",
        f"Command: `{ctx.command}`  ",
        f"Created {ctx.created} by dbql {ctx.version}. Inputs: {', '.join(f'`{r}`' for r in rs.roots)}.",
        "",
        f"{page.counts}; {len(rs.skipped)} skipped{page.excluded}.",
        "",
    ]
    for t in page.lead:
        lines.append(t.markdown("##"))
    lines += ["## Parameters and definitions", "", to_markdown(page.parameters)]
    if rs.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in rs.notes] + [""]
    lines += ["## Tables", ""]
    for t in page.tables:
        lines += [t.markdown(), "Files: " + ", ".join(f"[{Path(f).name}]({f})" for f in t.files), ""]
    lines += ["## Figures", ""]
    for env, f in page.figures:
        lines += [f"### {env}", ""] if env is not None else []
        pdf = f" ([PDF]({f.pdf}))" if f.pdf else ""
        lines += [f"![{f.title}]({f.png})", "", f"*{f.title}.* {f.caption}{pdf}", ""]
    for t in page.runs:
        lines += [f"## {t.title} ({len(t.data)})", "", to_markdown(t.display)]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path
