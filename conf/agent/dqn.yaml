# DQN (baseline): Q(s, ·) network, masked max in target and action selection;
# agent.mask=false is MoGym's DQN over all actions (docs/baselines.md)
# Shared hyperparameters (γ, lr, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.lr=0.01.
defaults:
  - /schema/agent/dqn@_here_
  - _self_

name: dqn
# agent.mask (default true; DQNConfig): false chooses among all |A| actions (MoGym)
