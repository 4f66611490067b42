"""A faithful, thesis-style reference of n-step DBQL_DP (thesis Alg. 1 + Alg. 3, with the
spec's fixes), to check our batched targets against and to benchmark our runner against.

Deliberately written the way the thesis describes it, not the way ``dbql_cli`` does it:
Python dicts and lists, one recursive DP per sampled state (memoized per learning step
in a dict, the thesis's "v-buffer"), one forward pass per leaf, states keyed by their
observation vector. Transitions come from an *oracle*: :class:`MogymOracle` runs on
MoGym (``momba.gym``, the environment the thesis used) with a dict cache of T(s);
:class:`CompiledOracle` serves the same interface from a compiled model (for tests).
"""

from __future__ import annotations

import copy
import random
import time
import warnings
from typing import Any

import numpy as np
import torch
from torch import nn

Key = Any  # a hashable state key
Outcomes = list[tuple[Key, float, float, bool]]  # (next state, probability, reward, terminal)


# -- oracles: T(s), stepping, features ------------------------------------------------------


class CompiledOracle:
    """The oracle interface over a CompiledModel's dict API (``model.transitions``)."""

    def __init__(self, model: Any, rng: np.random.Generator | None = None) -> None:
        self.model = model
        self.rng = rng or np.random.default_rng(0)
        self.cache: dict[Key, list[tuple[int, Outcomes]]] = {}

    def transitions(self, key: Key) -> list[tuple[int, Outcomes]]:
        if key not in self.cache:
            self.cache[key] = sorted(self.model.transitions(int(key)).items())
        return self.cache[key]

    def features(self, key: Key) -> list[float]:
        return self.model.features[int(key)].tolist()

    def reset(self) -> Key:
        return int(self.model.sample_initial(self.rng, 1)[0])

    def step(self, key: Key, action: int) -> tuple[Key, float, bool]:
        nxt, rew = self.model.step(np.asarray([key]), np.asarray([action]), self.rng)
        s = int(nxt[0])
        return s, float(rew[0]), bool(self.model.terminal[s])


class MogymOracle:
    """T(s) on MoGym's explorer with a dict cache keyed by the state vector (MoGym's own
    aggregation of outcomes), as a thesis-era agent would query ``available_transitions``;
    engine states are kept so that successors can be expanded in turn."""

    def __init__(
        self, network: Any, instance: Any, property_name: str, parameters: dict | None = None
    ) -> None:
        from momba.gym import create_generic_env, generic

        self.env = create_generic_env(
            network,
            instance,
            property_name,
            parameters=parameters or None,
            rewards=generic.Rewards(goal_reached=100, dead_end=-20, step_taken=0, invalid_action=0),
        )
        self.explorer = self.env.explorer
        self.states: dict[Key, Any] = {}  # state vector → engine state
        self.cache: dict[Key, list[tuple[int, Outcomes]]] = {}

    @classmethod
    def from_env_name(cls, name: str) -> MogymOracle:
        from momba import jani

        from dbql_cli.envs import registry

        cfg = registry.env_config(name)
        text, _ = registry.model_text(cfg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            network = jani.load_model(text)
        instances = [i for i in network.instances if i.automaton is not None]
        instance = next(i for i in instances if cfg.automaton in (None, i.automaton.name))
        prop = cfg.property or next(iter(network.ctx.properties))
        return cls(network, instance, prop, dict(cfg.parameters))

    def _remember(self, state: Any) -> Key:
        key = tuple(self.explorer._state_vector(state))
        self.states.setdefault(key, state)
        return key

    def transitions(self, key: Key) -> list[tuple[int, Outcomes]]:
        if key in self.cache:
            return self.cache[key]
        ex, state = self.explorer, self.states[key]
        result: list[tuple[int, Outcomes]] = []
        if not ex._has_terminated(state):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for action, available in enumerate(ex._ctx.action_resolver.available(state)):
                    if not available:
                        continue
                    chosen = ex._ctx.action_resolver.resolve(state.transitions, action)
                    dest: dict[Key, list] = {}
                    for transition in chosen:
                        for d in transition.destinations.support:
                            p_d = float(transition.destinations.get_probability(d)) / len(chosen)
                            for final, p in ex._explore_successors(d.state).items():
                                k = self._remember(final)
                                if k not in dest:
                                    dest[k] = [k, 0.0, ex._get_reward(final), ex._has_terminated(final)]
                                dest[k][1] += p * p_d
                    result.append((action, [tuple(v) for v in dest.values()]))
        self.cache[key] = result
        return result

    def features(self, key: Key) -> list[float]:
        return list(key)

    def reset(self) -> Key:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.explorer.reset()
        return self._remember(self.explorer.state)

    def step(self, key: Key, action: int) -> tuple[Key, float, bool]:
        self.explorer.state = self.states[key]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reward = self.explorer.step(action)
        return self._remember(self.explorer.state), float(reward), bool(self.explorer.has_terminated)


# -- Alg. 3, recursively ------------------------------------------------------------------------


class RecursiveDP:
    """DP(s, k) by recursion per sample, memoized in a dict per learning step."""

    def __init__(self, oracle: Any, net: nn.Module, gamma: float) -> None:
        self.oracle, self.net, self.gamma = oracle, net, gamma
        self.memo: dict[tuple[Key, int], float] = {}
        self.hits = self.misses = 0

    def value(self, key: Key) -> float:
        """V_θ'(s): one forward pass per leaf (as the thesis notes)."""
        with torch.no_grad():
            x = torch.tensor([self.oracle.features(key)], dtype=next(self.net.parameters()).dtype)
            return float(self.net(x)[0, 0])

    def dp(self, key: Key, k: int) -> float:
        if (key, k) in self.memo:
            self.hits += 1
            return self.memo[(key, k)]
        self.misses += 1
        if k == 0:
            result = self.value(key)
        else:
            best = None
            for _action, outcomes in self.oracle.transitions(key):
                q = 0.0
                for nxt, p, r, terminal in outcomes:
                    # Alg. 3 with the fix: R + γ·DP (the thesis prints R·DP); terminal: r only.
                    q += p * (r if terminal else r + self.gamma * self.dp(nxt, k - 1))
                best = q if best is None else max(best, q)
            result = 0.0 if best is None else best
        self.memo[(key, k)] = result
        return result

    def targets(self, keys: list[Key], n: int) -> list[float]:
        self.memo = {}  # V_θ' changes after every learning step
        return [self.dp(key, n) for key in keys]


# -- Alg. 1 (with expected n-step targets), thesis style -----------------------------------------


def mlp(in_features: int, out_features: int = 1) -> nn.Module:
    return nn.Sequential(
        nn.Linear(in_features, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, out_features)
    )


class ReferenceDBQL:
    """n-step DBQL_DP the way the thesis describes it (defaults from its §9.1)."""

    def __init__(
        self,
        oracle: Any,
        num_features: int,
        n: int,
        *,
        seed: int = 1,
        gamma: float = 0.99,
        lr: float = 0.005,
        tau: float = 0.005,
        learn_every: int = 20,
        batch_size: int = 25,
        capacity: int = 1_000_000,
        eps_start: float = 1.0,
        eps_end: float = 0.1,
        eps_decay: float = 0.999,
        max_steps: int = 100,
    ) -> None:
        random.seed(seed)
        torch.manual_seed(seed)
        self.oracle, self.n, self.gamma = oracle, n, gamma
        self.online = mlp(num_features)
        self.target = copy.deepcopy(self.online)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=lr)
        self.dp = RecursiveDP(oracle, self.target, gamma)
        self.tau, self.learn_every, self.batch_size, self.capacity = tau, learn_every, batch_size, capacity
        self.epsilon, self.eps_end, self.eps_decay, self.max_steps = eps_start, eps_end, eps_decay, max_steps
        self.buffer: list[Key] = []
        self.global_step = 0
        self.seconds = {"acting": 0.0, "learning_step": 0.0}

    def greedy(self, key: Key) -> int:
        """Eq. 2.4: argmax_a Σ p·[r + γ·V_θ(s')], one forward pass over the successors."""
        transitions = self.oracle.transitions(key)
        succ = [nxt for _, outcomes in transitions for nxt, _, _, _ in outcomes]
        with torch.no_grad():
            v = self.online(torch.tensor([self.oracle.features(s) for s in succ], dtype=torch.float32))[
                :, 0
            ].tolist()
        best, best_q, i = None, None, 0
        for action, outcomes in transitions:
            q = 0.0
            for _, p, r, terminal in outcomes:
                q += p * (r if terminal else r + self.gamma * v[i])
                i += 1
            if best_q is None or q > best_q:
                best, best_q = action, q
        return best

    def learn(self) -> None:
        keys = random.choices(self.buffer, k=self.batch_size)
        y = torch.tensor(self.dp.targets(keys, self.n), dtype=torch.float32)
        x = torch.tensor([self.oracle.features(k) for k in keys], dtype=torch.float32)
        loss = ((y - self.online(x)[:, 0]) ** 2).mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():  # θ' ← τθ + (1 − τ)θ' (the spec's fix of Alg. 1 line 20)
            for t, o in zip(self.target.parameters(), self.online.parameters()):
                t.mul_(1.0 - self.tau).add_(self.tau * o)

    def episode(self) -> tuple[float, int]:
        key, ret, length, terminal = self.oracle.reset(), 0.0, 0, False
        while not terminal and length < self.max_steps:
            started = time.perf_counter()
            if random.random() < self.epsilon:
                action = random.choice(self.oracle.transitions(key))[0]
            else:
                action = self.greedy(key)
            nxt, reward, terminal = self.oracle.step(key, action)
            self.buffer.append(key)
            if len(self.buffer) > self.capacity:
                self.buffer.pop(0)
            self.seconds["acting"] += time.perf_counter() - started
            ret, length, key = ret + reward, length + 1, nxt
            self.global_step += 1
            if self.global_step % self.learn_every == 0 and len(self.buffer) >= self.batch_size:
                started = time.perf_counter()
                self.learn()
                self.seconds["learning_step"] += time.perf_counter() - started
        self.epsilon = max(self.eps_end, self.epsilon * self.eps_decay)
        return ret, length
