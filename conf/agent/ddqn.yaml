# Double DQN: DQN whose target scores the online argmax with the target network;
# agent.mask=false is MoGym's DQN over all actions (docs/baselines.md)
# Other shared hyperparameters (γ, τ, learn_every, buffer, batch, hidden): the defaults of
# AgentConfig in dbql_cli/config.py (thesis §9.1); override e.g. agent.tau=0.01.
defaults:
  - /schema/agent/ddqn@_here_
  - _self_

name: ddqn
# Adam's learning rate 0.001, not AgentConfig's 0.005 (DDQN is our extension, not a thesis
# baseline). With 0.005 the near-zero early targets (reward 0 until a goal) still get
# full-size Adam steps, which kill most ReLUs (elevators, episode 250, seeds 1–5: 54–64 of
# 64 second-layer units dead; with 0.001: 31–50); 0.001 reaches GRP 1.0 earlier and more
# often. Measured on elevators under both implementations: docs/extending.md.
lr: 0.001
# agent.mask (default true; DDQNConfig): false chooses among all |A| actions (MoGym)
