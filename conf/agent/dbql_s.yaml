# DBQL with sample updates y = r + γ·V_θ'(s'); n > 1 adds the Rainbow n-step buffer
# Shared hyperparameters (γ, lr, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.lr=0.01.
defaults:
  - /schema/agent/dbql_s@_here_
  - _self_

name: dbql_s
