# @package _global_
# One cell of thesis_exploration: the thesis's DQN baseline, MoGym's DQN (docs/baselines.md):
# agent=dqn with agent.mask=false (a choice among all |A| actions) and exploration=egreedy.
# One choice, since the thesis's grid is not a product: DQN runs only with ε-greedy.
defaults:
  - override /agent: dqn
  - override /exploration: egreedy

agent:
  mask: false
