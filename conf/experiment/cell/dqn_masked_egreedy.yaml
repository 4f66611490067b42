# @package _global_
# An extra cell of thesis_exploration, beyond the thesis: dbql's masked DQN (agent.mask=true,
# the max and the greedy choice over the available actions only) with ε-greedy, beside the
# faithful unmasked dqn_egreedy, so that the report shows the effect of masking.
defaults:
  - override /agent: dqn
  - override /exploration: egreedy

agent:
  mask: true
