# The stability report of a sweep read back from MLflow, or of runs another tool trained (docs/your_own_runs.md):
#   python -m src.report [sweep_id=ID] [out=DIR] [mlflow.experiment=NAME] [mlflow.tracking_uri=URI]
#   python -m src.report source.kind=monitor|tensorboard|table source.path=PATH [curves.env_id=ID] ...
#   python -m src.report source.kind=mlflow source.experiment=NAME [source.metric=KEY] [curves.axis=steps] ...
# It writes OUT/report/ (report.md, setups.csv, runs.csv, verdicts.csv, figures) and prints report.md.
defaults:
  - report_schema         # src/config/schema.py
  - mlflow: local         # mlflow.tracking_uri and mlflow.experiment: the store and experiment the sweep is in
  - no_hydra_outputs
  - margins: default      # each metric's equivalence margin (conf/margins/default.yaml): margins.stable_gain=0.1
  - _self_

sweep_id: null            # null: the latest sweep of mlflow.experiment
out: .                    # the report goes to OUT/report/

source:                   # runs another tool trained, instead of a sweep (src/sources/read.py)
  kind: null              # mlflow | monitor (SB3) | tensorboard | table (CSV or parquet) | zoo (RL Zoo logs/);
                          # null: this project's sweep
  path: []                # monitor, tensorboard, table: a file or folder, or a list of them
  experiment: null        # mlflow: the experiment to read (null: mlflow.experiment)
  runs: []                # mlflow: run ids instead (default: the experiment's finished runs)
  filter: ""              # mlflow: an MLflow search filter, e.g. "params.algo = 'dqn'"
  metric: null            # the curve; null: episode_return (mlflow, monitor, zoo), rollout/ep_rew_mean
                          # (tensorboard), return (table); zoo: eval, its evaluations' mean return
  seed: seed              # the param, tag, column or pattern group that names the seed
  setup: []               # the params that define a setup ([]: every param but the seed)
  pattern: null           # monitor, tensorboard: a regex on each run folder's path (below source.path); group seed
                          # is the seed, each other group a setting (__ for a dot). null: CleanRL's fields for its
                          # folders (ENV__EXP__SEED__TIME), else the trailing number (src.sources.curves)
  run_column: run         # table: the columns of the run's name and of its steps
  step_column: step
  import_runs: true       # monitor, tensorboard, table: import the runs into mlflow.experiment first (once)

curves:                   # how those runs' curves are aligned and bounded (src/analysis/aligned.py)
  axis: null              # null: the source's own axis, steps for Monitor, TensorBoard and Zoo logs (runs that
                          # train for a number of steps), else episodes. episodes: each run's points in order, cut
                          # to the shortest run's; steps: a common grid of logged steps, each run's latest value
                          # at or before each step
  points: null            # axis steps: the grid's points (null: the fewest any run has on it)
  min_fraction: null      # runs shorter than this x the median run (points, or last step) are listed and left out;
                          # null: 0.5, and the report stops where the runs left out all fall in one level of a
                          # setting (it would compare that level's longer runs only); set it to report anyway
  r_min: null             # the least and greatest return of an episode (eqs. 5 and 8); null: from curves.env_id
  r_max: null
  env_id: null            # the env whose bounds apply (this project's presets, else its reward range); null: the
                          # runs' env.id (SB3's Monitor files name it), else their env.r_min and env.r_max
