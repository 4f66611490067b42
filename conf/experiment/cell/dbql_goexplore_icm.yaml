# @package _global_
# One cell of thesis_exploration: agent=dbql with exploration=goexplore_icm (one choice, since the
# thesis's grid is not a product: DQN runs only with ε-greedy).
defaults:
  - override /agent: dbql
  - override /exploration: goexplore_icm
