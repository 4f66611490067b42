# @package _global_
# thesis_nstep_timeout on racetrack: 1404 s of training, a policy every 56 s (thesis l. 753, Fig. 6.4 l. 791–792)
defaults:
  - override /env: racetrack

train:
  seconds: ${scaled:1404.0,${experiment.scale}}
  checkpoint_every_seconds: ${scaled:56.0,${experiment.scale}}
