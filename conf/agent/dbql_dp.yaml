# DBQL with the exact n-step expected target by dynamic programming (set n)
# Shared hyperparameters (γ, lr, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.lr=0.01.
defaults:
  - /schema/agent/dbql_dp@_here_
  - _self_

name: dbql_dp
