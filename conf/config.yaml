# `dbql run`: the composed experiment. Schemas (types, ranges): dbql_cli/config.py.
defaults:
  - dbql_schema
  - env: racetrack
  - agent: dbql
  - exploration: egreedy
  - logger: [csv]          # several: logger=[csv,tensorboard] or [csv,mlflow] (docs/tracking.md)
  - _self_

n: 1        # n-step parameter (dbql_dp, dbql_s, dbql_m); dqn and dbql are 1-step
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

dsmc:                 # evaluation during training (options as in `dbql dsmc --help`)
  every_checkpoint: false   # true: evaluate each checkpoint during training (time excluded from wall_time)
  method: both              # exact | smc | both
  eps_grp: 0.01
  eps_return: 1.0
  delta: 0.05
  horizons: null            # e.g. [100, inf]; null: the step limit T and unbounded
  sequential: false
  seed: 0

hydra:
  job:
    name: dbql
    chdir: false
  run:
    dir: outputs/runs/${env.name}/${agent.name}-${exploration.name}-n${n}/seed${seed}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  help:
    app_name: dbql run
    template: |-
      dbql run: train an agent on a JANI model (thesis Alg. 1–3; see docs/run-directory.md)

      Usage: dbql run [--resume RUN_DIR|MULTIRUN_DIR] [--dry-run] [-m] [group=option ...] [key=value ...]
        e.g.  dbql run agent=dbql_dp n=3 env=racetrack seed=1
              dbql run -m env=cdrive,racetrack agent=dbql,dbql_dp seed=1,2,3 hydra/launcher=joblib
              dbql run --resume outputs/runs/racetrack/dbql_dp-egreedy-n3/seed1/<timestamp> train.episodes=20000
              dbql run +experiment=thesis_nstep_episodes experiment.scale=0.05   (presets: docs/reproduce.md)
              dbql run --dry-run +experiment=thesis_exploration                  (list the jobs, run nothing)
              dbql run --resume outputs/multirun/thesis_exploration/<timestamp>  (continue a killed multirun)

      == Config groups (schema/* hold the structured-config schemas, not choices) ==
      $APP_CONFIG_GROUPS

      == Config (defaults; types and ranges are checked at start-up) ==
      $CONFIG

      Hydra's own options: dbql run --hydra-help
