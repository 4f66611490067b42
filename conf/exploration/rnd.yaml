# RND (Burda et al. 2019): ε-greedy acting; r_i = scale·‖predictor(s') − target(s')‖² is added
# to every transition of a TD target at learning time, computed with the current predictor
defaults:
  - /schema/exploration/rnd@_here_
  - _self_

name: rnd
start: 1.0           # ε-greedy, as in egreedy.yaml
end: 0.1
decay: 0.999
scale: 1.0           # reward scale
lr: 0.005
hidden: 64           # hidden width of the (fixed) target and the (trained) predictor
feature_dim: 32      # output size of both networks
update_every: 20     # one Adam step on each 20 consecutive observed transitions
normalize: false     # true: divide rewards by their running standard deviation
