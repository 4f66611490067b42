# @package _global_
# Thesis n-step experiments, sample efficiency (RQ 2.1): `dbql run -m +experiment=thesis_nstep_episodes`
# 2 envs × 2 agents × n ∈ {1,2,3} × 3 seeds = 36 jobs. Lines of ../shared/seed/000_83e2c9e983eb91a1.txt:
#   l. 744 (§6.3): "the n-step agents are trained on Cdrive and Racetrack [...] the training
#     episodes are fixed to 10,000 and the n-step agents also use ϵ-greedy for exploration"
#   l. 751: "The other two agents [DBQL_DP^n, DBQL_M^n] are trained on each environment using
#     three n-steps (n ∈ 1, 2, 3) and for each n-step on three random seeds"; l. 760: DBQL_S^n dropped
#   l. 762: "policies are extracted every 500 episodes"
#   l. 780–792 (Fig. 6.4, "N-step Experiments Summary", RQ 2.1 column): Cdrive, Racetrack;
#     DBQL_DP^n, DBQL_M^n; seeds 1,2,3; 10,000 episodes; policy extraction every 500 episodes.
# `experiment.scale=0.05`: 500 episodes, a checkpoint every 25 (the same 20 checkpoints).
defaults:
  - override /exploration: egreedy
  - override /hydra/launcher: joblib

experiment:
  name: thesis_nstep_episodes
  scale: 1.0

train:
  episodes: ${scaled:10000,${experiment.scale}}
  checkpoint_every_episodes: ${scaled:500,${experiment.scale}}

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/thesis_nstep_episodes/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      env: cdrive,racetrack
      agent: dbql_dp,dbql_m
      n: 1,2,3
      seed: 1,2,3
