# `dbql run`: the composed experiment. Schemas (types, ranges): dbql_cli/config.py.
defaults:
  - dbql_schema
  - env: racetrack
  - agent: dbql
  - exploration: egreedy
  - _self_

n: 1        # n-step parameter (dbql_dp, dbql_s); dqn and dbql are 1-step
seed: 1     # seeds Python, NumPy, torch and the env

train:
  episodes: 10000
  steps: null
  seconds: null
  max_episode_steps: ${env.max_steps}   # T
  checkpoint_every_episodes: 500
  checkpoint_every_seconds: null
  resume: false
  objective: sma100_return

hydra:
  job:
    name: dbql
    chdir: false
  run:
    dir: outputs/runs/${env.name}/${agent.name}-${exploration.name}-n${n}/seed${seed}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
