# @package _global_
# Thesis exploration experiments (RQ 1.1, 1.2): `dbql run -m +experiment=thesis_exploration`
# 3 envs × 8 cells × 3 seeds = 72 jobs (7 cells of the thesis, plus the masked DQN). Line numbers: ../shared/seed/000_83e2c9e983eb91a1.txt
#   l. 721 (§6.2): "DBQL agents with different exploration techniques are trained on Elevators,
#     Firewire and Blocksworld. The exploration techniques are ϵ-greedy, RND, ICM, NoisyNet and
#     Stochastic Go-Explore in two variants: one with ICM and with RND [...] As a baseline, DQN
#     using ϵ-greedy is trained on each environment as well. For each experiment the agents
#     train for 100,000 episodes, extracting policies every 1,000 episodes"
#   l. 768–778 (Fig. 6.4, "Exploration Experiments Summary"): the same agents, n-step 1,
#     seeds 1,2,3, 100,000 episodes, PET (policy extraction) 1,000, no timeout. (Its
#     "Environment: Cdrive, Racetrack" repeats the n-step box; §6.2 and chapter 7 use the
#     three QVBS models above.)
#   l. 1025 (§9.1): seeds 1, 2 and 3; hyperparameters = conf/agent/*.yaml, conf/exploration/*.yaml.
# `experiment.scale=0.05`: 5,000 episodes, a checkpoint every 50 (the same 100 checkpoints).
defaults:
  - override /hydra/launcher: joblib   # one job per core; hydra/launcher=submitit_slurm|ray for clusters

experiment:
  name: thesis_exploration
  scale: 1.0

n: 1
train:
  episodes: ${scaled:100000,${experiment.scale}}
  checkpoint_every_episodes: ${scaled:1000,${experiment.scale}}

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/thesis_exploration/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      env: elevators,firewire,blocksworld
      # agent + exploration as one choice (conf/experiment/cell/): DQN only with ε-greedy;
      # dqn_egreedy is the thesis's (MoGym's, unmasked) DQN, dqn_masked_egreedy our extra cell
      +experiment/cell: dqn_egreedy,dqn_masked_egreedy,dbql_egreedy,dbql_noisynet,dbql_icm,dbql_rnd,dbql_goexplore_icm,dbql_goexplore_rnd
      seed: 1,2,3
