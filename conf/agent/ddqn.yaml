# Double DQN: DQN whose target scores the online argmax with the target network;
# agent.mask=false is MoGym's DQN over all actions (docs/baselines.md)
# Shared hyperparameters (γ, lr, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.lr=0.01.
defaults:
  - /schema/agent/ddqn@_here_
  - _self_

name: ddqn
# agent.mask (default true; DDQNConfig): false chooses among all |A| actions (MoGym)
