"""MoGym semantics over the momba engine (spec §2), the basis of both backends: a JANI network
as a *decision MDP* over the states where the controlled automaton has a choice (or terminal
ones), uncontrolled steps between them collapsed (resolved uniformly). As momba.gym's
``GenericExplorer``, but states keyed by value (engine states hash by identity) and a working
by-label mode."""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Iterable, Iterator, Mapping, Sequence
from typing import Any

from momba import engine, model
from momba.engine import explore

from ..errors import DbqlError
from . import jani
from .model import ActionMode, ObservationMode, Rewards, Semantics  # noqa: F401 (public here too)

# momba's exploration cache keeps every state ever visited (gigabytes on racetrack).
explore.disable_exploration_cache()

StateKey = tuple[Hashable, ...]


def _flatten(value: Any, out: list[float]) -> None:
    if isinstance(value, (list, tuple)):
        for v in value:
            _flatten(v, out)
    else:
        out.append(float(value))


def _mixture(
    parts: Iterable[tuple[float, list[tuple[StateKey, float, Any]]]],
) -> list[tuple[StateKey, float, Any]]:
    """Σ weight · distribution over (state key, probability, engine state), merged by key."""
    merged: dict[StateKey, list[Any]] = {}
    for weight, distribution in parts:
        for key, p, raw in distribution:
            entry = merged.setdefault(key, [0.0, raw])
            entry[0] += weight * p
    return [(k, v[0], v[1]) for k, v in merged.items()]


def _freeze(value: Any) -> Hashable:
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


class StateKeyer:
    """State identity by value: variable values and JANI location names (the engine's own
    location names are numbered differently by each explorer of the same model)."""

    def __init__(self, translation: Any) -> None:
        declarations = translation.declarations
        self.variables = [d.identifier for d in declarations.globals_table.values() if not d.is_transient]
        for table in declarations.locals_table.values():
            self.variables += [d.identifier for d in table.values()]
        self.instances = list(translation.instance_names.values())
        self.locations = [
            {
                mangled: (loc.name if loc.name is not None else mangled)
                for mangled, loc in translation.reversed_instance_to_location_names[inst].items()
            }
            for inst in translation.instance_names
        ]

    def __call__(self, raw: Any) -> StateKey:
        values = tuple(map(raw.get_global_value, self.variables))
        if list in set(map(type, values)):  # arrays, hashable as nested tuples
            values = tuple(map(_freeze, values))
        return values + tuple(
            [names[raw.get_location_of(n)] for n, names in zip(self.instances, self.locations)]
        )


class MombaSemantics:
    """Decision-MDP view of a JANI network through the momba engine."""

    def __init__(
        self,
        network: model.Network,
        *,
        property_name: str,
        automaton: str | None = None,
        parameters: Mapping[str, Any] | None = None,
        semantics: Semantics = Semantics(),  # noqa: B008 (frozen)
    ) -> None:
        self.network = network
        self.semantics = semantics
        self.parameters = jani.check_parameters(network, dict(parameters or {}))
        self.instance = jani.controlled_instance(network, automaton)
        self.objective = jani.resolve_objective(network, property_name)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._explorer = engine.Explorer.new_discrete_time(
                    network, parameters=self.parameters or None
                )
        except Exception as exc:
            raise DbqlError(f"momba cannot explore this model: {str(exc).splitlines()[0]}") from None
        compiled = self._explorer._compiled
        self._raw = compiled.internal
        translation = compiled.translation
        self._instance_index = translation.instance_vector.index(self.instance)
        self._goal = self._explorer.compile_global_expression(self.objective.goal)._compiled
        self._bad = self._explorer.compile_global_expression(self.objective.bad)._compiled
        self.key = StateKeyer(translation)
        declarations = translation.declarations
        self._init_features(network, declarations)
        self._init_actions()

    def _init_features(self, network: model.Network, declarations: Any) -> None:
        """Feature order as MoGym: globals by name, then locals by name (spec §2)."""
        mode = self.semantics.observations
        groups: list[tuple[str, list[model.VariableDeclaration], Mapping[str, Any]]] = []
        globals_ = [v for v in network.ctx.global_scope.variable_declarations if not v.is_transient]
        groups.append(("", globals_, declarations.globals_table))
        others = sorted(
            (i for i in network.instances if i is not self.instance), key=lambda i: str(i.automaton.name)
        )
        instances = {
            ObservationMode.GLOBAL: [],
            ObservationMode.LOCAL: [self.instance],
            ObservationMode.ALL: [self.instance, *others],
        }[mode]
        for inst in instances:
            local = [v for v in inst.automaton.scope.variable_declarations if not v.is_transient]
            groups.append((f"{inst.automaton.name}.", local, declarations.locals_table[inst]))
        self._feature_variables: list[str] = []  # engine identifiers, in feature order
        self.feature_names: list[str] = []
        self.feature_low: list[float] = []
        self.feature_high: list[float] = []
        raw_init = self._initial_raw_states()[0]
        for prefix, decls, table in groups:
            for decl in sorted(decls, key=lambda v: v.identifier):
                ident = table[decl.identifier].identifier
                self._feature_variables.append(ident)
                values: list[float] = []
                _flatten(raw_init.get_global_value(ident), values)
                low, high = self._bounds(decl.typ)
                for i in range(len(values)):
                    suffix = f"[{i}]" if len(values) > 1 else ""
                    self.feature_names.append(f"{prefix}{decl.identifier}{suffix}")
                    self.feature_low.append(low)
                    self.feature_high.append(high)

    def _bounds(self, typ: Any) -> tuple[float, float]:
        while hasattr(typ, "element"):  # arrays: bounds of the element type
            typ = typ.element
        if isinstance(typ, model.types.BoundedType):
            low = jani.constant_value(typ.lower_bound, self.network, self.parameters)
            high = jani.constant_value(typ.upper_bound, self.network, self.parameters)
            return (-math.inf if low is None else low, math.inf if high is None else high)
        if isinstance(typ, model.types.BoolType):
            return (0.0, 1.0)
        return (-math.inf, math.inf)

    def _init_actions(self) -> None:
        edges = self.instance.automaton.edges
        if self.semantics.actions is ActionMode.EDGE:
            self.action_names = [f"edge{i}" for i in range(len(edges))]
            self._edge_to_action = list(range(len(edges)))
            return
        used = {e.action_pattern.action_type for e in edges if e.action_pattern is not None}
        labels = [t.label for t in self.network.ctx.action_types.values() if t in used]  # JANI file order
        has_silent = any(e.action_pattern is None for e in edges)
        self.action_names = labels + (["<silent>"] if has_silent else [])
        index = {label: i for i, label in enumerate(labels)}
        self._edge_to_action = [
            index[e.action_pattern.action_type.label] if e.action_pattern else len(labels) for e in edges
        ]

    @property
    def num_actions(self) -> int:
        return len(self.action_names)

    @property
    def num_features(self) -> int:
        return len(self.feature_names)

    def _initial_raw_states(self) -> list[Any]:
        return list(self._raw.initial_states())

    def features(self, raw: Any) -> list[float]:
        out: list[float] = []
        for ident in self._feature_variables:
            _flatten(raw.get_global_value(ident), out)
        return out

    def is_goal(self, raw: Any) -> bool:
        return bool(self._goal.evaluate(raw))

    def is_terminal(self, raw: Any, transitions: Sequence[Any] | None = None) -> bool:
        if transitions is None:
            transitions = raw.transitions()
        return not transitions or bool(self._bad.evaluate(raw)) or self.is_goal(raw)

    def _controlled_edge(self, transition: Any) -> int | None:
        for instance_index, edge_index in transition.numeric_reference_vector():
            if instance_index == self._instance_index:
                return edge_index
        return None

    def _is_final(self, raw: Any, transitions: Sequence[Any]) -> bool:
        return self.is_terminal(raw, transitions) or any(
            self._controlled_edge(t) is not None for t in transitions
        )

    def closure(
        self, raw: Any, memo: dict[StateKey, list[tuple[StateKey, float, Any]]] | None = None
    ) -> list[tuple[StateKey, float, Any]]:
        """Distribution over the first decision/terminal states reached from ``raw``, uncontrolled
        steps resolved uniformly; ``memo`` caches intermediate states' closures (e.g. racetrack ticks)."""
        memo = {} if memo is None else memo
        root_key = self.key(raw)
        # Iterative post-order DFS: intermediate chains can be hundreds of steps long.
        in_progress: set[StateKey] = set()
        stack: list[tuple[StateKey, Any, list[tuple[float, StateKey, Any]] | None]] = [(root_key, raw, None)]
        while stack:
            key, state, children = stack.pop()
            if key in memo:
                continue
            if children is None:
                transitions = state.transitions()
                if self._is_final(state, transitions):
                    memo[key] = [(key, 1.0, state)]
                    continue
                share = 1.0 / len(transitions)
                children = []
                for t in transitions:
                    for dest in t.destinations():
                        succ = dest.successor()
                        children.append((share * float(dest.probability()), self.key(succ), succ))
                in_progress.add(key)
                stack.append((key, state, children))
                for _, child_key, child in children:
                    if child_key not in memo:
                        if child_key in in_progress:
                            raise DbqlError(
                                "the model has a cycle of uncontrolled steps; MoGym semantics "
                                "(collapsing uncontrolled steps) is undefined for it"
                            )
                        stack.append((child_key, child, None))
                continue
            memo[key] = _mixture((prob, memo[child_key]) for prob, child_key, _ in children)
            in_progress.discard(key)
        return memo[root_key]

    def initial_distribution(self, memo: dict | None = None) -> list[tuple[StateKey, float, Any]]:
        """The episode start: the JANI initial state(s) stepped to the first decision state."""
        memo = {} if memo is None else memo
        raws = self._initial_raw_states()
        return _mixture((1.0 / len(raws), self.closure(raw, memo)) for raw in raws)

    def decision_transitions(
        self, raw: Any, memo: dict | None = None
    ) -> Iterator[tuple[int, list[tuple[StateKey, float, Any]]]]:
        """Per available action of a non-terminal decision state: its outcome distribution."""
        memo = {} if memo is None else memo
        by_action: dict[int, list[Any]] = {}
        for t in raw.transitions():
            edge = self._controlled_edge(t)
            if edge is not None:
                by_action.setdefault(self._edge_to_action[edge], []).append(t)
        for action in sorted(by_action):
            transitions = by_action[action]
            share = 1.0 / len(transitions)  # several transitions per action: uniform (MoGym)
            dests = (dest for t in transitions for dest in t.destinations())
            yield (
                action,
                _mixture((share * float(d.probability()), self.closure(d.successor(), memo)) for d in dests),
            )
