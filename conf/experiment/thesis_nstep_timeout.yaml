# @package _global_
# Thesis n-step experiments, time efficiency (RQ 2.2): `dbql run -m +experiment=thesis_nstep_timeout`
# The cells of thesis_nstep_episodes under a wall-clock budget instead of an episode budget:
# 2 envs × 2 agents × n ∈ {1,2,3} × 3 seeds = 36 jobs. Lines of ../shared/seed/000_83e2c9e983eb91a1.txt:
#   l. 753: "For Cdrive, the returns have converged after approximately 5000 episodes which
#     equals an execution time of about 283 seconds. On Racetrack [...] 1404 seconds. For both
#     the matrix (DBQL_M^n) and the DP agent (DBQL_DP^n) the timeout experiments use these
#     convergence times as threshold"
#   l. 762: "for the timeout experiments the policy extraction time is chosen such that 25
#     policies are gathered each experiment" (283/11 ≈ 25.7, 1404/56 ≈ 25.1)
#   l. 791–792 (Fig. 6.4, RQ 2.2 column): PET Cdrive 11 s, Racetrack 56 s; timeout Cdrive
#     283 s, Racetrack 1404 s; no episode budget.
# The env and its budget are one choice (conf/experiment/timeout/<env>.yaml).
# `experiment.scale=0.05`: 14.15 s / 70.2 s with a checkpoint every 0.55 s / 2.8 s.
# The budgets are training seconds (train.seconds; checkpoint and log time excluded, see
# docs/run-directory.md), measured on this machine, not on the thesis's.
defaults:
  - override /exploration: egreedy
  - override /hydra/launcher: joblib

experiment:
  name: thesis_nstep_timeout
  scale: 1.0

train:
  episodes: null
  checkpoint_every_episodes: null

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/thesis_nstep_timeout/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      +experiment/timeout: cdrive,racetrack
      agent: dbql_dp,dbql_m
      n: 1,2,3
      seed: 1,2,3
