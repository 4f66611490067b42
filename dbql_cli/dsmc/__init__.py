"""Deep statistical model checking of checkpoints, exact and statistical (spec §6): ``bounds``,
``smc``, ``exact``, ``reference`` (optimal and random values), ``runner`` (``dbql dsmc``), ``cli``."""

from __future__ import annotations

from .bounds import Precision, clopper_pearson, okamoto_n
from .exact import exact, policy_actions
from .reference import optimal_policy, optimal_reference, random_reference
from .runner import DsmcOptions, evaluate_checkpoint, run_dsmc
from .smc import smc

__all__ = [
    "DsmcOptions",
    "Precision",
    "clopper_pearson",
    "evaluate_checkpoint",
    "exact",
    "okamoto_n",
    "optimal_policy",
    "optimal_reference",
    "random_reference",
    "policy_actions",
    "run_dsmc",
    "smc",
]
