# DBQL_M^n, the matrix agent (set n): max over all paths of length <= n of R̂ + C·V_θ'(leaf)
# Shared hyperparameters (γ, lr, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.lr=0.01.
defaults:
  - /schema/agent/dbql_m@_here_
  - _self_

name: dbql_m
# agent.weighted (default true): false uses plain path returns (the overestimation)
# agent.cache_mb (default 512): memory bound of the per-state path cache (DBQLMConfig)
