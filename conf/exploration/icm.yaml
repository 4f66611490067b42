# ICM (Pathak et al. 2017): ε-greedy acting; r_i = η/2·‖φ̂(s') − φ(s')‖² is added to every
# transition of a TD target at learning time, computed with the current module
defaults:
  - /schema/exploration/icm@_here_
  - _self_

name: icm
start: 1.0           # ε-greedy, as in egreedy.yaml
end: 0.1
decay: 0.999
eta: 1.0             # η: reward scale
beta: 0.25           # loss = β·L_forward + (1 − β)·L_inverse
lr: 0.005
hidden: 64           # hidden width of encoder, inverse and forward model
feature_dim: 32      # size of φ(s)
update_every: 20     # one Adam step on each 20 consecutive observed transitions
normalize: false     # true: divide rewards by their running standard deviation
