"""Sample sizes, confidence intervals and the sequential stopping rule of SMC (spec §6).

Okamoto/Hoeffding: N = ⌈(b − a)²·ln(2/δ) / (2ε²)⌉ runs put the mean of values in [a, b]
within ε w.p. ≥ 1 − δ. GRP intervals are Clopper–Pearson (never wider than Hoeffding, so
the Okamoto N always gives ±ε); returns use Hoeffding, and in sequential mode also
Maurer–Pontil's empirical Bernstein bound (narrow when returns vary little). No CLT
intervals: unsound at these sample sizes near 0 or 1. Sequential mode fixes a geometric
grid of looks in advance and splits δ over them (union bound: δ/2 for the last look, whose
N guarantees ±ε, δ/(2(K−1)) for each other), so stopping at the first look within ±ε is
sound; it runs at most 1.19× the fixed N (GRP: ln(80)/ln(40)).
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
    """Maurer–Pontil empirical-Bernstein interval (each side at δ/2); ``variance`` is the
    unbiased sample variance of the ``n`` values in ``[low, high]``."""
    if n < 2:
        return low, high
    log_term = math.log(4.0 / delta)
    h = math.sqrt(2.0 * max(variance, 0.0) * log_term / n) + 7.0 * (high - low) * log_term / (3.0 * (n - 1))
    return max(low, mean - h), min(high, mean + h)


@dataclasses.dataclass(frozen=True)
class Precision:
    """±ε on GRP (and on the return; None: reported but not determining N), at δ."""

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
        final = dataclasses.replace(p, delta=p.delta / 2).fixed_n()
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
    """Estimates and intervals from run counts and sums; cut-off runs count as failures
    (return 0). With ``unknown_cut_off`` (unbounded, capped runs) the intervals are widened
    soundly: low ends as if each cut-off run returned ``return_low``, high ends ``return_high``."""
    grp = goals / n
    ret = return_sum / n
    extra = cut_off if unknown_cut_off else 0
    lo, _ = clopper_pearson(goals, n, delta)
    _, hi = clopper_pearson(goals + extra, n, delta)
    a, b = p.return_low, p.return_high
    if bernstein and extra == 0 and n >= 2:
        # Intersection of Hoeffding and empirical Bernstein, each at δ/2 (union bound).
        var = max(0.0, (return_sq_sum - n * ret * ret) / (n - 1))
        h_lo, h_hi = hoeffding_interval(ret, n, delta / 2, a, b)
        e_lo, e_hi = empirical_bernstein_interval(ret, var, n, delta / 2, a, b)
        r_lo, r_hi = max(h_lo, e_lo), min(h_hi, e_hi)
    else:
        r_lo = hoeffding_interval(ret + extra * a / n, n, delta, a, b)[0]
        r_hi = hoeffding_interval(ret + extra * b / n, n, delta, a, b)[1]
    return Estimate(n, grp, lo, hi, ret, r_lo, r_hi, cut_off, delta)


def narrow_enough(e: Estimate, p: Precision) -> bool:
    """Whether the intervals lie within ±ε of the estimates (the sequential stopping test)."""
    tol = 1e-12  # floating noise in the Beta quantiles must not block a guaranteed stop
    ok = max(e.grp - e.grp_low, e.grp_high - e.grp) <= p.eps_grp + tol
    if p.eps_return is not None:
        ok = ok and max(e.ret - e.ret_low, e.ret_high - e.ret) <= p.eps_return + tol
    return bool(ok)
