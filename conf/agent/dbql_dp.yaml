# DBQL with the exact n-step expected target by dynamic programming (set n)
defaults:
  - /schema/agent/dbql_dp@_here_
  - _self_

name: dbql_dp
gamma: 0.99
lr: 0.005
tau: 0.005            # soft update θ' ← τθ + (1−τ)θ'
learn_every: 20       # environment steps between learning steps
buffer_capacity: 1000000
batch_size: 25
hidden: [64, 64]
