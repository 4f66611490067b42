"""Sample sizes, confidence intervals and the sequential stopping rule of SMC (spec §6).

Fixed sample size (what ``modes`` does). The Okamoto/Hoeffding bound: for i.i.d. values
in ``[a, b]`` and ``N = ⌈(b − a)² · ln(2/δ) / (2ε²)⌉`` runs, the sample mean is within ε
of the true mean with probability ≥ 1 − δ. GRP (values in {0, 1}) with ε = 0.01,
δ = 0.05 needs 18,445 runs; returns in [−20, 100] with ε = 1 need 26,560.

Intervals. GRP: Clopper–Pearson (exact binomial, via the Beta quantiles). Its half-widths
never exceed the Hoeffding half-width ``sqrt(ln(2/δ) / (2n))`` (Hoeffding bounds the
binomial tails that Clopper–Pearson inverts), so with the Okamoto N the interval is
always within ±ε of the estimate. Returns: Hoeffding, and in sequential mode also the
empirical-Bernstein bound of Maurer & Pontil (2009, Thm. 4), which is much narrower when
the returns vary little (e.g. a policy that almost always reaches the goal). CLT
intervals are not used: they are unsound at these sample sizes for p near 0 or 1.

Sequential mode (:class:`SequentialSchedule`). Looking at the data after every batch and
stopping "when the interval is narrow enough" is unsound with fixed-δ intervals (optional
stopping). We fix in advance a geometric grid of look points ``n_1 < … < n_K`` and split
δ over them (union bound): the final look ``n_K`` gets δ/2 and each of the K − 1 earlier
looks gets δ / (2(K − 1)). Then, with probability ≥ 1 − δ, *every* interval computed at a
look contains the true value, whatever data-dependent rule picks the look we stop at;
stopping at the first look whose interval is within ±ε of the estimate therefore gives
an estimate within ε with probability ≥ 1 − δ. ``n_K`` is the Okamoto N for δ/2, where
the interval is guaranteed narrow enough, so the rule always stops — after at most
1.19× (GRP: ln(80)/ln(40)) the fixed N, and often far earlier when p is near 0 or 1.
"""

from __future__ import annotations

import dataclasses
import math

from scipy.stats import beta


def okamoto_n(eps: float, delta: float, width: float = 1.0) -> int:
    """Runs needed so that P(|mean − μ| > ε) ≤ δ for values in an interval of ``width``."""
    if not eps > 0:
        raise ValueError(f"eps must be > 0, got {eps}")
    if not 0 < delta < 1:
        raise ValueError(f"delta must be in (0, 1), got {delta}")
    # Round before ceil so that e.g. 26,559.999999 (floating noise) is not taken as 26,560.
    return int(math.ceil(round(width**2 * math.log(2.0 / delta) / (2.0 * eps**2), 6)))


def hoeffding_halfwidth(n: int, delta: float, width: float = 1.0) -> float:
    """Two-sided Hoeffding half-width for the mean of ``n`` values in an interval of ``width``."""
    if n <= 0:
        return math.inf
    return width * math.sqrt(math.log(2.0 / delta) / (2.0 * n))


def clopper_pearson(k: int, n: int, delta: float) -> tuple[float, float]:
    """Two-sided Clopper–Pearson interval at level 1 − δ for ``k`` successes in ``n`` trials."""
    if n <= 0:
        return 0.0, 1.0
    lo = 0.0 if k <= 0 else float(beta.ppf(delta / 2, k, n - k + 1))
    hi = 1.0 if k >= n else float(beta.ppf(1 - delta / 2, k + 1, n - k))
    return lo, hi


def hoeffding_interval(mean: float, n: int, delta: float, low: float, high: float) -> tuple[float, float]:
    """Hoeffding interval for the mean of ``n`` values in ``[low, high]`` (clipped to it)."""
    h = hoeffding_halfwidth(n, delta, high - low)
    return max(low, mean - h), min(high, mean + h)


def empirical_bernstein_interval(
    mean: float, variance: float, n: int, delta: float, low: float, high: float
) -> tuple[float, float]:
    """Maurer–Pontil empirical-Bernstein interval (two-sided: each side at δ/2).

    ``variance`` is the unbiased sample variance of the ``n`` values in ``[low, high]``.
    """
    if n < 2:
        return low, high
    log_term = math.log(4.0 / delta)
    h = math.sqrt(2.0 * max(variance, 0.0) * log_term / n) + 7.0 * (high - low) * log_term / (3.0 * (n - 1))
    return max(low, mean - h), min(high, mean + h)


@dataclasses.dataclass(frozen=True)
class Precision:
    """What one SMC evaluation must achieve: ±ε on GRP (and on the return, if set), at δ.

    ``eps_return=None`` means the return is reported (with its interval) but does not
    determine N.
    """

    eps_grp: float = 0.01
    eps_return: float | None = 1.0
    delta: float = 0.05
    return_low: float = -20.0
    return_high: float = 100.0

    def fixed_n(self) -> int:
        """The Okamoto N serving both measures (one set of runs)."""
        n = okamoto_n(self.eps_grp, self.delta)
        if self.eps_return is not None:
            n = max(n, okamoto_n(self.eps_return, self.delta, self.return_high - self.return_low))
        return n


@dataclasses.dataclass(frozen=True)
class SequentialSchedule:
    """The look points and the δ spent at each (see the module docstring)."""

    looks: tuple[int, ...]
    deltas: tuple[float, ...]

    @classmethod
    def for_precision(cls, p: Precision, first: int = 500) -> SequentialSchedule:
        final = okamoto_n(p.eps_grp, p.delta / 2)
        if p.eps_return is not None:
            final = max(final, okamoto_n(p.eps_return, p.delta / 2, p.return_high - p.return_low))
        looks = [final]
        while looks[-1] // 2 >= first:
            looks.append(looks[-1] // 2)
        looks.reverse()
        k = len(looks)
        if k == 1:
            return cls((final,), (p.delta,))
        early = p.delta / (2 * (k - 1))
        return cls(tuple(looks), tuple([early] * (k - 1) + [p.delta / 2]))

    @property
    def max_runs(self) -> int:
        return self.looks[-1]


@dataclasses.dataclass(frozen=True)
class Estimate:
    """Point estimates and intervals of one SMC evaluation."""

    n: int
    grp: float
    grp_low: float
    grp_high: float
    ret: float
    ret_low: float
    ret_high: float
    cut_off: int
    delta: float  # the δ the intervals were computed at (smaller than requested after a sequential look)


def estimate(
    goals: int,
    n: int,
    return_sum: float,
    return_sq_sum: float,
    cut_off: int,
    delta: float,
    p: Precision,
    *,
    unknown_cut_off: bool = False,
    bernstein: bool = False,
) -> Estimate:
    """Estimates and intervals from run counts and sums.

    Cut-off runs count as not reaching the goal (return 0). With ``unknown_cut_off``
    (unbounded horizon, where the runs were only capped for practicality) their outcome
    is unknown, so the intervals are widened soundly: the lower ends as if every cut-off
    run failed (return ``return_low``), the upper ends as if it reached the goal
    (``return_high``).
    """
    grp = goals / n
    ret = return_sum / n
    extra = cut_off if unknown_cut_off else 0
    lo, _ = clopper_pearson(goals, n, delta)
    _, hi = clopper_pearson(goals + extra, n, delta)
    a, b = p.return_low, p.return_high
    ret_lo_mean = ret + extra * (a - 0.0) / n
    ret_hi_mean = ret + extra * (b - 0.0) / n
    if bernstein and extra == 0 and n >= 2:
        # Intersection of Hoeffding and empirical Bernstein, each at δ/2 (union bound).
        var = max(0.0, (return_sq_sum - n * ret * ret) / (n - 1))
        h_lo, h_hi = hoeffding_interval(ret, n, delta / 2, a, b)
        e_lo, e_hi = empirical_bernstein_interval(ret, var, n, delta / 2, a, b)
        r_lo, r_hi = max(h_lo, e_lo), min(h_hi, e_hi)
    else:
        r_lo = hoeffding_interval(ret_lo_mean, n, delta, a, b)[0]
        r_hi = hoeffding_interval(ret_hi_mean, n, delta, a, b)[1]
    return Estimate(n, grp, lo, hi, ret, r_lo, r_hi, cut_off, delta)


def narrow_enough(e: Estimate, p: Precision) -> bool:
    """Whether the intervals lie within ±ε of the estimates (the sequential stopping test)."""
    tol = 1e-12  # floating noise in the Beta quantiles must not block a guaranteed stop
    ok = max(e.grp - e.grp_low, e.grp_high - e.grp) <= p.eps_grp + tol
    if p.eps_return is not None:
        ok = ok and max(e.ret - e.ret_low, e.ret_high - e.ret) <= p.eps_return + tol
    return bool(ok)
