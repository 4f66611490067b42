"""The report's figures (matplotlib, Agg), each as PNG and PDF, of the kinds ``order.KINDS``.
Colours are fixed per configuration (``variant_colours``) and per n (``N_COLOURS``); lines
are thinned to ``MAX_LINE_POINTS`` points (the tables use all)."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing as mp
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a display (must precede pyplot)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from .analysis import AXES, AXIS_COLUMN, MEASURES, Analysis, envs, families  # noqa: E402
from .order import DIAGNOSTIC_PANELS, KINDS, THESIS_GRID, TIMER_SECTIONS, ordered_configs  # noqa: E402

MAX_LINE_POINTS = 2000
STYLE = {"figure.figsize": (7.0, 4.3), "figure.dpi": 100, "savefig.dpi": 150, "pdf.fonttype": 3}
STYLE |= {"font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10, "legend.fontsize": 8}
STYLE |= {"axes.grid": True, "grid.alpha": 0.3, "axes.spines.top": False, "axes.spines.right": False}
STYLE |= {"legend.frameon": False, "lines.linewidth": 1.8}
#: Colourblind-safe (Okabe–Ito first), then tab10-like extras: the colours of n > 7.
PALETTE = tuple(
    "#0072B2 #E69F00 #009E73 #D55E00 #CC79A7 #56B4E9 #F0E442 #000000 "
    "#8C564B #7F7F7F #BCBD22 #17BECF #9467BD #FF9896 #98DF8A #C5B0D5".split()
)
#: Colours of the configurations outside the thesis grid (dbql_dp by n, dbql_m, …), in
#: legend order: distinct from the thesis colours, readable on white (yellow last).
SPARE_PALETTE = tuple("#9467BD #8C564B #17BECF #BCBD22 #7F7F7F #FF9896 #98DF8A #C5B0D5 #F0E442".split())
#: One colour per n-step value, the same in every report.
N_COLOURS = {1: "#0072B2", 2: "#E69F00", 3: "#009E73", 4: "#D55E00", 5: "#CC79A7", 6: "#56B4E9", 7: "#000000"}
#: The thesis grid's fixed colours (Okabe–Ito, colourblind-safe; black for the DQN baseline).
THESIS_COLOURS = dict(
    zip(THESIS_GRID, "#000000 #0072B2 #E69F00 #009E73 #D55E00 #CC79A7 #56B4E9".split(), strict=True)
)
MEASURE_LABEL = {"return": "expected return", "grp": "goal-reaching probability (GRP)"}
AXIS_LABEL = {"episodes": "episode", "time": "wall time [s]"}
TIMER_LABEL = {s: s.replace("_", " ") for s in TIMER_SECTIONS} | {"target": "target computation"}
TIMER_LABEL |= {"backprop": "backpropagation", "matrix_build": "matrix building"}


@dataclasses.dataclass(frozen=True)
class Figure:
    """One written figure: its kind, file stem (under ``figures/``), title and caption."""

    kind: str
    stem: str
    title: str
    caption: str
    env: str
    with_pdf: bool = True

    @property
    def png(self) -> str:
        return f"figures/{self.stem}.png"

    @property
    def pdf(self) -> str | None:
        """The PDF's path, or None when the report was made with ``--no-pdf``."""
        return f"figures/{self.stem}.pdf" if self.with_pdf else None


def n_colour(n: int) -> str:
    return N_COLOURS.get(int(n), PALETTE[(int(n) - 1) % len(PALETTE)])


def variant_colours(a: Analysis) -> dict[str, str]:
    """A fixed colour per configuration, the same in every figure of the report: the first
    variant of each thesis (agent, exploration) pair keeps its ``THESIS_COLOURS`` colour in
    every report; the others take the next spare colour in legend order."""
    if a.configs.empty:
        return {}
    ordered = ordered_configs(a.configs.drop_duplicates("variant"))
    out: dict[str, str] = {}
    for c in ordered:
        fixed = THESIS_COLOURS.get((c["agent"], c["exploration"]))
        if fixed is not None and fixed not in out.values():
            out[c["variant"]] = fixed
    others = [c["variant"] for c in ordered if c["variant"] not in out]
    return out | {v: SPARE_PALETTE[i % len(SPARE_PALETTE)] for i, v in enumerate(others)}


def slug(*parts: object) -> str:
    text = "-".join(str(p) for p in parts if p not in (None, ""))
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", text).strip("_")


def _thin(x: np.ndarray, y: np.ndarray, limit: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    if len(x) <= limit:
        return x, y
    idx = np.unique(np.concatenate([np.arange(0, len(x), int(np.ceil(len(x) / limit))), [len(x) - 1]]))
    return x[idx], y[idx]


def _finish(fig, ax, out: Path, figure: Figure, legend: bool = True) -> Figure:
    """Put the legend below the axes (it never hides a curve), write PNG and PDF (unless
    :func:`make_figures` was asked for PNG only), close."""
    handles, labels = ax.get_legend_handles_labels()
    if legend and handles:
        ncol = 1 if len(handles) <= 3 else 2 if len(handles) <= 8 else 3
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=ncol)
    fig.savefig(out / f"{figure.stem}.png", bbox_inches="tight")
    with_pdf = bool(_SHARED.get("pdf", True))
    if with_pdf:
        fig.savefig(out / f"{figure.stem}.pdf", bbox_inches="tight")
    plt.close(fig)
    return dataclasses.replace(figure, with_pdf=with_pdf)


def _drawn(a: Analysis, rows: Sequence, measure: str, axis: str) -> list[tuple]:
    """(config, curves) of the ``rows`` with a curve on ``axis``: training ("train") or DSMC ``measure``."""
    curves = [
        (c, a.train.get(c["group"]) if measure == "train" else a.dsmc.get(c["group"], {}).get(measure))
        for c in rows
    ]
    return [(c, cur) for c, cur in curves if cur is not None and axis in cur.mean]


def _train_lines(ax, tc, axis: str, colour: str, label: str, alpha: float) -> None:
    for s in tc.seeds.values():
        x = s.episode if axis == "episodes" else s.wall_time
        ax.plot(*_thin(x, s.sma), color=colour, lw=0.7, alpha=alpha)
    ax.plot(*_thin(*tc.mean[axis]), color=colour, lw=2.0, label=label)


def _train_axes(ax, a: Analysis, axis: str, title: str) -> None:
    ax.plot([], [], color="0.45", lw=0.8, alpha=0.6, label="thin: single seeds")
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set(xlabel=AXIS_LABEL[axis], ylabel=f"training return (SMA, k = {a.params.sma_window})", title=title)


def _dsmc_axes(ax, a: Analysis, env: str, measure: str, axis: str, title: str) -> None:
    """The optimal (ceiling) and random (floor) values within the horizon, and the labels."""
    for name, ref, style in (
        ("optimal", a.optimal, {"color": "black", "ls": "--", "lw": 1.0}),
        ("random policy", a.random, {"color": "0.35", "ls": ":", "lw": 1.2}),
    ):
        value = ref.get(env, {}).get(measure)
        if value is not None:
            ax.axhline(value, **style, label=f"{name} within H={a.horizon.get(env)}: {value:.4g}")
    if measure == "grp":
        ax.set_ylim(-0.03, 1.03)
    ax.set(xlabel=AXIS_LABEL[axis], ylabel=f"DSMC {MEASURE_LABEL[measure]}", title=title)


def _loess_text(a: Analysis) -> str:
    return f"LOESS (frac = {a.params.loess_frac:.3g}, it = {a.params.loess_it})"


def plotted(a: Analysis, env: str, dsmc: bool) -> str:
    """The caption's last sentences: which seeds, and (DSMC figures) which method and horizon."""
    seeds = sorted({int(s) for s in a.rs.runs.loc[a.rs.runs["env"] == env, "seed"]})
    mine = a.configs[a.configs["env"] == env]
    per = "/".join(str(int(k)) for k in sorted(set(mine["seeds"])))
    text = f" Seeds {', '.join(map(str, seeds))} ({per} per configuration)."
    if dsmc:
        methods = {m for g in mine["group"] for cur in a.dsmc.get(g, {}).values() for m in cur.methods}
        how = ", ".join(sorted(methods)) or "no"
        text += f" DSMC: {how} evaluation of the greedy policy, horizon H = {a.horizon.get(env)} decisions."
    return text


def training_figure(a: Analysis, env: str, axis: str, out: Path, colours: dict[str, str]) -> Figure | None:
    drawn = _drawn(a, ordered_configs(a.configs[a.configs["env"] == env]), "train", axis)
    if not drawn:
        return None
    fig, ax = plt.subplots()
    for c, tc in drawn:
        label = f"{c['variant']} (mean of {c['seeds']} seeds)"
        _train_lines(ax, tc, axis, colours[c["variant"]], label, 0.35)
    _train_axes(ax, a, axis, f"{env}: training return")
    caption = (
        f"Simple moving average of the last {a.params.sma_window} training returns; thin lines are single "
        "seeds, thick lines the mean over seeds (where every seed has data)." + plotted(a, env, False)
    )
    title = f"{env}: training return by {AXIS_LABEL[axis]}"
    return _finish(fig, ax, out, Figure("training", slug("training", env, axis), title, caption, env))


def dsmc_figure(
    a: Analysis, env: str, measure: str, axis: str, out: Path, colours: dict[str, str]
) -> Figure | None:
    drawn = _drawn(a, ordered_configs(a.configs[a.configs["env"] == env]), measure, axis)
    if not drawn:
        return None
    fig, ax = plt.subplots()
    for c, cur in drawn:
        colour = colours[c["variant"]]
        for s in cur.seeds.values():
            ax.scatter(s[AXIS_COLUMN[axis]], s["value"], s=7, color=colour, alpha=0.25, linewidths=0)
        # The data the tables use: the seed means of the checkpoints, as points.
        ax.scatter(*cur.mean[axis], s=22, color=colour, edgecolors="white", linewidths=0.5, zorder=3)
        x, y = cur.smooth[axis]
        label = f"{c['variant']} (mean of {c['seeds']} seeds; line: LOESS)"
        ax.plot(x, y, color=colour, lw=1.8, marker="o" if len(x) == 1 else None, label=label)
    ax.scatter([], [], s=7, color="0.45", alpha=0.4, label="small dots: single seeds")
    h = a.horizon.get(env)
    _dsmc_axes(ax, a, env, measure, axis, f"{env}: DSMC {MEASURE_LABEL[measure]} of the checkpoints, H = {h}")
    caption = (
        f"Large dots: the mean over seeds of each checkpoint (the data every table uses); small dots: "
        f"single seeds; lines: {_loess_text(a)} through the seed means, for display only; dashed: the "
        f"optimal value (ceiling), dotted: the uniform random policy (floor), both within the same "
        f"horizon H = {h}." + plotted(a, env, True)
    )
    title = f"{env}: DSMC {MEASURE_LABEL[measure]} by {AXIS_LABEL[axis]} (horizon {h})"
    return _finish(fig, ax, out, Figure("dsmc", slug("dsmc", measure, env, axis), title, caption, env))


def nstep_figure(a: Analysis, key: tuple, fam, measure: str, axis: str, out: Path) -> Figure | None:
    env, agent, exploration = key[0], key[1], key[2]
    extra = [f"{k}={v}" for k, v in zip(a.rs.group_by, key[3:], strict=False)]
    drawn = _drawn(a, [c for _, c in fam.iterrows()], measure, axis)
    if not drawn:
        return None
    fig, ax = plt.subplots()
    title = " · ".join([env, agent, exploration, *extra])
    if measure == "train":
        for c, tc in drawn:
            _train_lines(ax, tc, axis, n_colour(c["n"]), f"n = {c['n']} (mean of {c['seeds']} seeds)", 0.3)
        k = a.params.sma_window
        _train_axes(ax, a, axis, f"{title}: training return by n")
        caption = (
            f"Training return SMA (k = {k}) per n: thin lines single seeds, thick lines the mean over seeds."
            + plotted(a, env, False)
        )
        what = "training return"
    else:
        for c, cur in drawn:
            colour = n_colour(c["n"])
            ax.scatter(*cur.mean[axis], s=14, color=colour, alpha=0.55, linewidths=0)
            ax.plot(*cur.smooth[axis], color=colour, lw=2.0, label=f"n = {c['n']} (LOESS of the seed means)")
        h = a.horizon.get(env)
        heading = f"{title}: DSMC {'GRP' if measure == 'grp' else 'return'} by n, H = {h}"
        _dsmc_axes(ax, a, env, measure, axis, heading)
        caption = (
            f"Dots: DSMC {MEASURE_LABEL[measure]} (horizon H = {h}) of the checkpoints, mean over seeds; "
            f"lines: {_loess_text(a)}, for display only; dashed: optimal within H; dotted: the uniform "
            "random policy within H." + plotted(a, env, True)
        )
        what = f"DSMC {MEASURE_LABEL[measure]} (H = {h})"
    stem, title = slug("nstep", env, agent, exploration, *extra, measure, axis), f"{title}: {what} by n"
    return _finish(fig, ax, out, Figure("nstep", stem, f"{title} and {AXIS_LABEL[axis]}", caption, env))


def iqm_figure(a: Analysis, env: str, out: Path, colours: dict[str, str]) -> Figure | None:
    st = a.seedstats
    if st is None or st.iqm.empty or env not in set(st.iqm["env"]):
        return None
    f = st.iqm[st.iqm["env"] == env]
    variants = list(dict.fromkeys(f["variant"]))
    labels = list(dict.fromkeys(f["budget"]))
    fig, ax = plt.subplots(figsize=(7.0, 0.5 + 0.45 * len(variants) * len(labels) ** 0.5 + 1.2))
    height = 0.8 / max(1, len(labels))
    markers = ("o", "s", "^", "D", "v")
    for j, label in enumerate(labels):
        ax.plot([], [], marker=markers[j % len(markers)], color="0.3", ls="none", label=label)
        for i, v in enumerate(variants):
            r = f[(f["variant"] == v) & (f["budget"] == label)]
            if r.empty:
                continue
            r = r.iloc[0]
            y = i + (j - (len(labels) - 1) / 2) * height
            ax.plot([r["iqm_low"], r["iqm_high"]], [y, y], color=colours.get(v, "0.3"), lw=5, alpha=0.45)
            ax.plot([r["iqm"]], [y], marker=markers[j % len(markers)], color=colours.get(v, "0.3"), ms=6)
    ax.set_yticks(range(len(variants)), variants, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(-0.03, 1.03)
    h = a.horizon.get(env)
    ax.set(xlabel=f"IQM of the DSMC GRP over seeds (H = {h})", title=f"{env}: IQM with 95 % bootstrap CIs")
    caption = (
        f"Markers: interquartile mean over seeds of the DSMC GRP (H = {h}) at the final checkpoint and at "
        f"the budgets; bars: 95 % stratified-bootstrap percentile intervals ({st.reps} resamples). With "
        f"{int(f['runs'].min())} runs per configuration the intervals are wide." + plotted(a, env, True)
    )
    title = f"{env}: IQM of the GRP with stratified-bootstrap intervals (rliable)"
    return _finish(fig, ax, out, Figure("seedstats", slug("iqm", env), title, caption, env))


def profile_figure(a: Analysis, env: str, out: Path, colours: dict[str, str]) -> Figure | None:
    from .seedstats import PROFILE_TAUS

    st = a.seedstats
    if st is None or not st.profiles.get(env):
        return None
    fig, ax = plt.subplots()
    for variant, y, lo, hi in st.profiles[env]:
        colour = colours.get(variant, "0.3")
        ax.step(PROFILE_TAUS, y, where="post", color=colour, lw=1.8, label=variant)
        ax.fill_between(PROFILE_TAUS, lo, hi, step="post", color=colour, alpha=0.12, linewidth=0)
    opt = a.optimal.get(env, {}).get("grp")
    what = "final GRP / optimal GRP" if opt is not None and opt > 0 else "final GRP"
    ax.set(
        xlabel=f"τ ({what}, H = {a.horizon.get(env)})",
        ylabel="fraction of runs with score > τ",
        title=f"{env}: performance profile",
        ylim=(-0.03, 1.03),
    )
    caption = (
        f"For each τ, the share of runs (seeds) whose {what} exceeds τ; bands: 95 % bootstrap intervals "
        f"({st.reps} resamples). A curve above another is better for every threshold." + plotted(a, env, True)
    )
    title = f"{env}: performance profile of the final policies (rliable)"
    return _finish(fig, ax, out, Figure("seedstats", slug("profile", env), title, caption, env))


def timers_figure(a: Analysis, env: str, out: Path) -> Figure | None:
    t = a.rs.timers
    runs = a.rs.runs[a.rs.runs["env"] == env]
    t = t[t["env"] == env] if not t.empty else t
    sections = [s for s in TIMER_SECTIONS if not t.empty and (t["section"] == s).any()]
    panels = sections + (["cache"] if runs["cache_hit_rate"].notna().any() else [])
    if not panels:
        return None
    fams = [(k, f) for k, f in families(a) if k[0] == env]
    ns = sorted({int(n) for _, f in fams for n in f["n"]})
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.1 * rows), squeeze=False)
    width = 0.8 / max(1, len(ns))
    names = [" · ".join(str(v) for v in k[1:]) for k, _ in fams]
    for ax, panel in zip(axes.flat, panels, strict=False):
        for j, n in enumerate(ns):
            heights, lo, hi, xs = [], [], [], []
            for i, (_, f) in enumerate(fams):
                g = f[f["n"] == n]
                if g.empty:
                    continue
                group = g["group"].iloc[0]
                if panel == "cache":
                    vals = runs.loc[runs["group"] == group, "cache_hit_rate"].dropna().to_numpy() * 100
                else:
                    vals = t[(t["group"] == group) & (t["section"] == panel)]["mean"].to_numpy(float) * 1e3
                if not len(vals):
                    continue
                m = float(np.mean(vals))
                xs.append(i + (j - (len(ns) - 1) / 2) * width)
                heights.append(m)
                # max(0, ...): the mean of equal floats can exceed their min by rounding
                lo.append(max(0.0, m - float(np.min(vals))))
                hi.append(max(0.0, float(np.max(vals)) - m))
            if xs:
                ax.bar(xs, heights, width=width, color=n_colour(n), yerr=[lo, hi], capsize=2)
        ax.set_xticks(range(len(fams)), names, rotation=20, ha="right", fontsize=8)
        ax.set_title(TIMER_LABEL.get(panel, "cache hit rate (v-buffer)"))
        ax.set_ylabel("hit rate [%]" if panel == "cache" else "mean time [ms]")
        ax.grid(axis="x", visible=False)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    handles = [Line2D([0], [0], color=n_colour(n), lw=6) for n in ns]
    fig.suptitle(f"{env}: timers by agent and n (mean over seeds; whiskers: range over seeds)")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    labels = [f"n = {n}" for n in ns]
    fig.legend(handles, labels, loc="upper right", ncol=len(ns), bbox_to_anchor=(1.0, 0.955))
    caption = (
        "Mean seconds per call of each timed section (timers.json, in ms), and the share of cache "
        "look-ups that hit; bars are means over seeds, whiskers the range over seeds."
        + plotted(a, env, False)
    )
    figure = Figure("timers", slug("timers", env), f"{env}: timers by agent and n", caption, env)
    return _finish(fig, axes.flat[0], out, figure, legend=False)


def diagnostics_figure(a: Analysis, env: str, out: Path, colours: dict[str, str]) -> Figure | None:
    """One panel per learning diagnostic (episodes.csv): per seed, the mean of its values over
    the last k episodes (those without a learning step have none), by episode; one colour
    per configuration."""
    frame = a.rs.episodes[a.rs.episodes["env"] == env]
    panels = [c for c in DIAGNOSTIC_PANELS if c in frame.columns and frame[c].notna().any()]
    if not panels:
        return None
    k = a.params.sma_window
    cols = 3 if len(panels) > 4 else 2
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(11.0, 2.6 * rows + 0.8), squeeze=False)
    for c in ordered_configs(a.configs[a.configs["env"] == env]):
        runs = frame[frame["group"] == c["group"]]
        for i, (_, f) in enumerate(runs.groupby("seed", sort=True)):
            x = f["episode"].to_numpy(float)
            for ax, column in zip(axes.flat, panels):
                y = f[column] if column == "buffer_fill" else f[column].rolling(k, min_periods=1).mean()
                y = y.to_numpy(float)
                label = c["variant"] if i == 0 else None
                ax.plot(*_thin(x, y), color=colours[c["variant"]], lw=0.8, alpha=0.8, label=label)
    for ax, column in zip(axes.flat, panels):
        ax.set_title(DIAGNOSTIC_PANELS[column], fontsize=9)
        ax.set_xlabel(AXIS_LABEL["episodes"], fontsize=8)
        if column in ("loss", "grad_norm", "td_error") and (frame[column] > 0).any():
            ax.set_yscale("log")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    ncol = max(1, min(4, len(handles), 110 // max(len(label) for label in labels)))  # fit the width
    fig.legend(handles, labels, loc="lower center", ncol=ncol, bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    caption = (
        f"Learning diagnostics from episodes.csv: each line is one seed, the mean over the last {k} "
        "episodes of the episode's mean over its learning steps (the buffer: its entries at the "
        "episode's end); loss, |TD error| and gradient norm on a log scale. The target's intrinsic "
        "part is the mean bonus of the transitions its targets scored, the extrinsic part the rest "
        "(docs/run-directory.md)." + plotted(a, env, False)
    )
    figure = Figure("diagnostics", slug("diagnostics", env), f"{env}: learning diagnostics", caption, env)
    return _finish(fig, axes.flat[0], out, figure, legend=False)


def _tasks(
    a: Analysis, kinds: Sequence[str], axes: Sequence[str], out: Path
) -> list[tuple[str, Callable, tuple]]:
    """(name, function, arguments after the Analysis) of every figure to draw, in report order."""
    colours = variant_colours(a)
    tasks: list[tuple[str, Callable, tuple]] = []
    for env in envs(a):
        if "training" in kinds:
            tasks += [(f"training {env} {x}", training_figure, (env, x, out, colours)) for x in axes]
        if "dsmc" in kinds:
            for m in MEASURES:
                tasks += [(f"dsmc {m} {env} {x}", dsmc_figure, (env, m, x, out, colours)) for x in axes]
        if "nstep" in kinds:
            for key, fam in families(a):
                if key[0] != env or fam["n"].nunique() < 2:
                    continue
                name = " ".join(map(str, key))
                for m in ("train", *MEASURES):
                    tasks += [(f"nstep {name} {m} {x}", nstep_figure, (key, fam, m, x, out)) for x in axes]
        if "seedstats" in kinds:
            tasks.append((f"iqm {env}", iqm_figure, (env, out, colours)))
            tasks.append((f"profile {env}", profile_figure, (env, out, colours)))
        if "timers" in kinds:
            tasks.append((f"timers {env}", timers_figure, (env, out)))
        if "diagnostics" in kinds:
            tasks.append((f"diagnostics {env}", diagnostics_figure, (env, out, colours)))
    return tasks


# Set in the parent before forking workers, so that they inherit the analysis instead of
# receiving it pickled (it holds every episode of every run).
_SHARED: dict[str, object] = {}


def _draw(index: int) -> tuple[Figure | None, str | None]:
    """Draw task ``index`` of ``_SHARED``; a failure becomes a note, not an exception."""
    a, tasks = _SHARED["analysis"], _SHARED["tasks"]
    what, fn, args = tasks[index]  # type: ignore[index]
    try:
        with plt.rc_context(STYLE):
            return fn(a, *args), None
    except Exception as exc:
        # One figure that cannot be drawn must not cost the whole report; it is reported.
        if os.environ.get("DBQL_DEBUG"):
            raise
        plt.close("all")
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return None, f"figure {what} could not be drawn ({type(exc).__name__}: {msg})"


def default_jobs() -> int:
    """Worker processes for figures: the CPUs this process may use, at most 4."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(4, cpus))


def make_figures(
    a: Analysis,
    out: Path,
    kinds: Sequence[str] = KINDS,
    axes: Sequence[str] = AXES,
    progress: Callable[[str], None] | None = None,
    jobs: int | None = None,
    pdf: bool = True,
) -> list[Figure]:
    """Write every asked-for figure under ``out`` (PNG, and PDF if ``pdf``: saving a PDF costs
    about as much as drawing the PNG); returns them in report order. With ``jobs`` > 1 forked
    workers draw them (matplotlib is single-threaded); same files."""
    out.mkdir(parents=True, exist_ok=True)
    tasks = _tasks(a, kinds, axes, out)
    jobs = default_jobs() if jobs is None else max(1, jobs)
    if progress:
        progress(f"{len(tasks)} figures ({min(jobs, len(tasks)) or 1} process(es))")
    _SHARED.update(analysis=a, tasks=tasks, pdf=pdf)
    try:
        # fork only where it is safe and cheap: not after torch started its thread pools
        # (possible when a caller imported it; `dbql report` itself never does).
        can_fork = "fork" in mp.get_all_start_methods() and "torch" not in sys.modules
        if jobs > 1 and len(tasks) > 1 and can_fork:
            with cf.ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=mp.get_context("fork")) as pool:
                results = list(pool.map(_draw, range(len(tasks))))
        else:
            results = [_draw(i) for i in range(len(tasks))]
    finally:
        _SHARED.clear()
    a.rs.notes.extend(note for _, note in results if note)
    return [f for f, _ in results if f is not None]
