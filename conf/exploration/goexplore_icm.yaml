# Stochastic Go-Explore with ICM (thesis Alg. 5): the `icm` technique (its keys and defaults,
# as in icm.yaml; the schema below restates them, so override them here or on the command line)
# + an archive of trajectories sampled ∝ priority to return to before exploring
defaults:
  - icm@_here_
  - /schema/exploration/goexplore_icm@_here_
  - _self_

name: goexplore_icm
capacity: 100000       # archive entries (trie nodes); when full the lowest-priority leaf is evicted
min_size: 50           # explore directly while the archive holds fewer entries
return_epsilon: null   # probability of a return at episode start; null: the ε-greedy ε
return_weight: 0.01    # priority = intrinsic + return_weight·max(B, 0) − replay_penalty·replays
replay_penalty: 0.0
# true (the thesis): an entry ending in a terminal state is a return target like any other,
# B = the entry's own return; false: it never is, and B is the best return reached through
# an entry (docs/goexplore.md measures both: no gain from false)
return_to_terminal: true
