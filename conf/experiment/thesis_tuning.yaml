# @package _global_
# Thesis hyperparameter tuning (§6.1.3): `dbql run +experiment=thesis_tuning`
# Lines of ../shared/seed/000_83e2c9e983eb91a1.txt:
#   l. 713: "the common hyperparameters are tuned by using DQN on Racetrack [...] Tuning is
#     done by sampling 20 configurations of predefined parameter values and evaluating the
#     policies using DSMC."
#   l. 717: "Each agent trained for tuning trains for a total of 100,000 steps on an
#     environment and on a single seed"; the result is §9.1 (l. 1025–1035; conf/agent/*.yaml).
# Differences, by design (docs/reproduce.md): the objective is the mean of train.objective
# (SMA-100 training return) over seeds 1, 2, 3, trained one after another inside each
# trial (train.seeds), so that one lucky seed cannot win; the thesis used one seed and
# DSMC of the best checkpoint. The thesis does not list its "predefined parameter values";
# the choices below bracket its §9.1 result. 20 trials × 3 seeds = 60 runs.
# Resumable: the study lives in <sweep dir>/optuna.db; `dbql run --resume <sweep dir>`
# runs the trials still missing. At the end the best configuration is written as an agent
# preset, <sweep dir>/best/agent/dqn_tuned.yaml: `dbql run agent=<that file> ...`.
# `experiment.scale=0.05`: 5,000 steps per seed.
defaults:
  - override /env: racetrack
  - override /agent: dqn
  - override /exploration: egreedy
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe
  - override /hydra/launcher: joblib

experiment:
  name: thesis_tuning
  scale: 1.0

seed: 1
train:
  episodes: null
  steps: ${scaled:100000,${experiment.scale}}
  seeds: [1, 2, 3]
  objective: sma100_return

hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/multirun/thesis_tuning/${now:%Y-%m-%d_%H-%M-%S}
  callbacks:
    tuning:
      _target_: dbql_cli.tuning.TuningCallback
  sweeper:
    direction: maximize
    study_name: thesis_tuning
    storage: sqlite:///${hydra.sweep.dir}/optuna.db
    n_trials: 20
    n_jobs: 2          # trials launched together (one per core here; more on a cluster)
    sampler:
      seed: 1
    params:
      agent.lr: choice(0.0005, 0.001, 0.005, 0.01)
      agent.tau: choice(0.001, 0.005, 0.01, 0.05)
      agent.learn_every: choice(1, 5, 10, 20, 50)
      agent.batch_size: choice(16, 25, 32, 64, 128)
      exploration.decay: choice(0.99, 0.995, 0.999, 0.9995)
