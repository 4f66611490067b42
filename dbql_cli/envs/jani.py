"""JANI models loaded with momba, and what an env needs from one (spec §2): the network,
its open constants, the controlled automaton instance and a property's reach-avoid objective."""

from __future__ import annotations

import dataclasses
import json
import operator
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from momba import jani, model
from momba.model import expressions, operators, properties

from ..errors import DbqlError


@dataclasses.dataclass(frozen=True)
class Objective:
    """Reach-avoid objective ``P[ safe U goal ]``: goal = ψ, bad = ¬φ."""

    goal: model.Expression
    bad: model.Expression


def load_network(path: Path) -> model.Network:
    """Parse a JANI file into a momba network; malformed files give a one-line error."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise DbqlError(f"cannot read model file {path}: {exc.strerror}") from None
    return load_text(text, str(path))


def load_text(text: str, path: str = "<model>") -> model.Network:
    """Parse JANI text (``path`` names it in error messages)."""
    try:
        json.loads(text)
    except json.JSONDecodeError as exc:
        raise DbqlError(f"{path} is not valid JSON ({exc.msg} at line {exc.lineno})") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return jani.load_model(text)
    except Exception as exc:  # momba raises many exception types for bad JANI
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DbqlError(f"{path} is not a valid JANI model: {msg}") from None


def property_names(network: model.Network) -> list[str]:
    return [p.name for p in network.ctx.properties.values()]


def resolve_objective(network: model.Network, property_name: str) -> Objective:
    """The reach-avoid objective of the named property (MoGym's ``_extract_property``)."""
    names = property_names(network)
    if property_name not in names:
        raise DbqlError(f"unknown property {property_name!r}; the model has: {', '.join(names) or 'none'}")
    prop: Any = network.ctx.get_property_definition_by_name(property_name).expression
    if isinstance(prop, properties.Aggregate):
        predicate = prop.predicate
        if not (
            isinstance(predicate, properties.StateSelector)
            and predicate.predicate is properties.StatePredicate.INITIAL
        ):
            raise DbqlError(f"property {property_name!r}: only filters over initial states are supported")
        prop = prop.values
    if isinstance(prop, properties.Probability):
        prop = prop.formula
    if isinstance(prop, properties.UnaryPathFormula) and (
        prop.operator is operators.UnaryPathOperator.EVENTUALLY
    ):
        return Objective(goal=prop.formula, bad=expressions.ensure_expr(False))
    if isinstance(prop, properties.BinaryPathFormula) and (
        prop.operator is operators.BinaryPathOperator.UNTIL
    ):
        if getattr(prop, "step_bounds", None) is not None or getattr(prop, "time_bounds", None) is not None:
            raise DbqlError(f"property {property_name!r} is step/time bounded; use an unbounded one")
        return Objective(goal=prop.right, bad=expressions.logic_not(prop.left))
    raise DbqlError(f"property {property_name!r} is not a reach-avoid property (P[φ U ψ] or P[F ψ])")


def controlled_instance(network: model.Network, automaton: str | None) -> model.Instance:
    """The automaton instance whose nondeterminism the agent resolves."""
    instances = list(network.instances)
    names = [inst.automaton.name for inst in instances]
    if automaton is None:
        if len(instances) != 1:
            raise DbqlError(
                f"the model has {len(instances)} automata ({', '.join(names)}); "
                "set env.automaton to the controlled one"
            )
        return instances[0]
    for inst in instances:
        if inst.automaton.name == automaton:
            return inst
    raise DbqlError(f"unknown automaton {automaton!r}; the model has: {', '.join(names)}")


def check_parameters(network: model.Network, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """Open constants must all be given a value, and only open constants may be given one."""
    declared = {c.identifier: c for c in network.ctx.global_scope.constant_declarations}
    open_names = sorted(n for n, c in declared.items() if c.value is None)
    unknown = sorted(set(parameters) - set(open_names))
    if unknown:
        raise DbqlError(
            f"unknown model parameter(s) {', '.join(unknown)}; open constants are: "
            f"{', '.join(open_names) or 'none'}"
        )
    missing = [n for n in open_names if n not in parameters]
    if missing:
        raise DbqlError(
            f"missing value for model parameter(s) {', '.join(missing)}; "
            f"set them with env.parameters.<name>=<value>"
        )
    return {name: parameters[name] for name in open_names}


def constant_value(
    expr: model.Expression | None, network: model.Network, parameters: Mapping[str, Any]
) -> float | None:
    """Evaluate a constant integer/real expression (type bounds), or None if not constant."""
    if expr is None:
        return None
    if isinstance(expr, expressions.IntegerConstant):
        return float(expr.integer)
    if isinstance(expr, expressions.BooleanConstant):
        return float(expr.boolean)
    if isinstance(expr, expressions.RealConstant):
        return float(expr.as_float)
    if isinstance(expr, expressions.Name):
        if expr.identifier in parameters:
            return float(parameters[expr.identifier])
        for c in network.ctx.global_scope.constant_declarations:
            if c.identifier == expr.identifier:
                return constant_value(c.value, network, parameters)
        return None
    if isinstance(expr, expressions.ArithmeticBinary):
        left = constant_value(expr.left, network, parameters)
        right = constant_value(expr.right, network, parameters)
        fn = _ARITHMETIC.get(expr.operator)
        return None if left is None or right is None or fn is None else fn(left, right)
    return None


_ARITHMETIC = {
    operators.ArithmeticBinaryOperator.ADD: operator.add,
    operators.ArithmeticBinaryOperator.SUB: operator.sub,
    operators.ArithmeticBinaryOperator.MUL: operator.mul,
}
