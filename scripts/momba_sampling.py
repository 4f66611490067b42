"""Which outcome probabilities momba.gym samples wrongly, per benchmark model, exactly.

momba 0.6.12's ``Distribution.pick`` (momba/utils/distribution.py) draws
``outcome = randint(0, D) / D`` with D the largest denominator of the distribution's
probabilities — ``randint`` includes both ends, so there are D + 1 equally likely
outcomes — and returns the first element whose cumulative probability is >= outcome.
momba.gym builds every distribution from the engine's floats (momba/engine/explore.py,
``Distribution({destination: destination.probability ...})``, ``Fraction(float)``), so

- the first destination of an edge is drawn with (⌊c₁·D⌋ + 1) / (D + 1), destination k
  with (⌊c_k·D⌋ − ⌊c_{k−1}·D⌋) / (D + 1) (c = cumulative probabilities);
- a float like 0.9 has D >= 2^53: the error is ~1e-16 or less;
- a dyadic probability with a small denominator is biased: 1/2 : 1/2 → 2/3 : 1/3,
  3/4 : 1/4 → 4/5 : 1/5.

This script enumerates every reachable state of each model through our semantics (the
same engine transitions momba.gym samples from), collects the distinct destination
distributions of the edges, and prints the Markdown table of docs/momba-sampling.md.
With ``--firewire`` it also compiles firewire with momba's sampled probabilities and
computes its best GRP within 100 decisions (exact model: 1/4; momba.gym: 4/9).

    PYTHONPATH=$PWD python scripts/momba_sampling.py [--firewire]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses as d
from fractions import Fraction
from typing import Any

from dbql_cli.envs import registry
from dbql_cli.envs.compile import compile_with_index
from dbql_cli.envs.optimal import optimal_value

#: The envs whose model is a shared benchmark file (in $DBQL_MODEL_PATH), in table order.
MODELS = ("elevators", "blocksworld", "cdrive2", "cdrive3", "cdrive", "firewire", "racetrack_mogym")


def momba_pick_probabilities(probs: tuple[float, ...]) -> tuple[Fraction, ...]:
    """The exact probabilities with which momba's ``Distribution.pick`` returns each
    element, given the engine's float probabilities in momba's order."""
    fr = [Fraction(p) for p in probs]
    denominator = max(f.denominator for f in fr)
    counts, cum, prev = [], Fraction(0), -1
    for f in fr:
        cum += f
        upto = min(denominator, (cum * denominator).__floor__())  # outcomes m/D <= cum
        counts.append(upto - prev)
        prev = upto
    # outcomes above the last cumulative sum (a sum < 1) raise in momba; none here
    return tuple(Fraction(c, denominator + 1) for c in counts)


class _Raw:
    """An engine state whose transitions carry momba.gym's sampled probabilities."""

    __slots__ = ("inner", "seen")

    def __init__(self, inner: Any, seen: collections.Counter) -> None:
        self.inner = inner
        self.seen = seen

    def transitions(self) -> list[Any]:
        return [_Transition(t, self.seen) for t in self.inner.transitions()]

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


@d.dataclass
class _Dest:
    inner: Any
    p: float
    seen: collections.Counter

    def probability(self) -> float:
        return self.p

    def successor(self) -> _Raw:
        return _Raw(self.inner.successor(), self.seen)


class _Transition:
    def __init__(self, inner: Any, seen: collections.Counter) -> None:
        self._inner = inner
        self._seen = seen

    def numeric_reference_vector(self) -> Any:
        return self._inner.numeric_reference_vector()

    def destinations(self) -> list[_Dest]:
        dests = list(self._inner.destinations())
        probs = tuple(float(x.probability()) for x in dests)  # what momba.gym's Distribution gets
        self._seen[probs] += 1
        biased = momba_pick_probabilities(probs)
        return [_Dest(x, float(b), self._seen) for x, b in zip(dests, biased, strict=True)]


def _unwrap(raw: Any) -> Any:
    return raw.inner if isinstance(raw, _Raw) else raw


class _Eval:
    def __init__(self, compiled: Any) -> None:
        self._compiled = compiled

    def evaluate(self, raw: Any) -> Any:
        return self._compiled.evaluate(_unwrap(raw))


def _biased_semantics(name: str, seen: collections.Counter) -> Any:
    """Our semantics of the env, stepping through ``_Raw`` states: every edge's
    distribution is recorded in ``seen`` and replaced by momba.gym's sampled one."""
    sem = registry.momba_semantics(registry.env_config(name))
    sem._goal, sem._bad = _Eval(sem._goal), _Eval(sem._bad)
    initial = sem._initial_raw_states
    sem._initial_raw_states = lambda: [_Raw(r, seen) for r in initial()]
    return sem


def distributions(name: str) -> collections.Counter:
    """Every distinct destination distribution (engine floats) of the model's edges."""
    seen: collections.Counter = collections.Counter()
    compile_with_index(_biased_semantics(name, seen))
    return seen


def biased_model(name: str) -> Any:
    """The env's compiled model with the outcome probabilities momba.gym samples."""
    return compile_with_index(_biased_semantics(name, collections.Counter()))[0]


def _fmt(f: Fraction) -> str:
    if f.denominator < 10**6:
        return str(f)
    return f"{float(f):.17g}"


def _show(fs: tuple[Fraction, ...]) -> str:
    """``a : b : ...``; long distributions as ``first, then k × rest`` (e.g. uniform starts)."""
    if len(fs) <= 4:
        return " : ".join(_fmt(f) for f in fs)
    rest = set(fs[1:])
    if len(rest) == 1:
        return f"{_fmt(fs[0])}, then {len(fs) - 1} × {_fmt(fs[1])}"
    return f"{len(fs)} outcomes: {_fmt(fs[0])}, …"


def table() -> str:
    lines = [
        "| env | file | edge distribution (model) | edges | momba.gym samples | largest error |",
        "|---|---|---|--:|---|--:|",
    ]
    for name in MODELS:
        file = registry.env_config(name).file
        seen = distributions(name)
        for probs, count in sorted(seen.items(), key=lambda kv: (-len(kv[0]), kv[0])):
            if len(probs) < 2:
                continue
            exact = tuple(Fraction(p) for p in probs)
            got = momba_pick_probabilities(probs)
            err = max(abs(a - b) for a, b in zip(exact, got, strict=True))
            model, sampled = _show(exact), _show(got)
            lines.append(f"| {name} | {file} | {model} | {count} | {sampled} | {float(err):.3g} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--firewire", action="store_true", help="also firewire's best GRP within 100 decisions")
    args = ap.parse_args()
    print(table())
    if args.firewire:
        exact = optimal_value(registry.load_model("firewire"), "goal", 100)
        biased = optimal_value(biased_model("firewire"), "goal", 100)
        print(f"\nfirewire, best GRP within 100 decisions: exact {exact!r}, momba.gym's sampling {biased!r}")


if __name__ == "__main__":
    main()
