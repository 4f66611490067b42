# @package _global_
# thesis_nstep_timeout on cdrive: 283 s of training, a policy every 11 s (thesis l. 753, Fig. 6.4 l. 791–792)
defaults:
  - override /env: cdrive

train:
  seconds: ${scaled:283.0,${experiment.scale}}
  checkpoint_every_seconds: ${scaled:11.0,${experiment.scale}}
