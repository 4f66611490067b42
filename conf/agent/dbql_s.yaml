# DBQL with sample updates y = r + γ·V_θ'(s'); n > 1 adds the Rainbow n-step buffer
defaults:
  - /schema/agent/dbql_s@_here_
  - _self_

name: dbql_s
gamma: 0.99
lr: 0.005
tau: 0.005            # soft update θ' ← τθ + (1−τ)θ'
learn_every: 20       # environment steps between learning steps
buffer_capacity: 1000000
batch_size: 25
hidden: [64, 64]
