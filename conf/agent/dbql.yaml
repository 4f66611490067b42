# DBQL with expected 1-step updates (= dbql_dp with n = 1)
# Shared hyperparameters (γ, lr, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.lr=0.01.
defaults:
  - /schema/agent/dbql@_here_
  - _self_

name: dbql
