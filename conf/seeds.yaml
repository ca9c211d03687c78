# Regenerate docs/seeds.md: the paper's grid with 100 seeds at 50 and 300 episodes and DQN at 300 (each a
# python -m src.train sweep; one already finished in the store is skipped), the grid with seeds=auto, the default
# Optuna study, then the document:
#   python -m src.seeds [seeds=100] [set_size=10] [out=DIR] [mlflow.tracking_uri=URI]
defaults:
  - seeds_schema          # src/config/schema.py
  - mlflow: local
  - no_hydra_outputs
  - _self_

mlflow:
  experiment: seeds       # the experiment the sweeps go to and are read back from
out: null                 # null: the project's docs/; the document is OUT/seeds.md
extra: []                 # overrides added to every sweep, e.g. "extra=['train.episodes=4']"
seeds: 100                # seeds of each grid (seed=range(seeds))
set_size: 10              # the disjoint sets of seeds each verdict is checked on, and the seeds it is predicted from
sweeps: [DDQN 50, DDQN 300, DQN 300]  # the grids it runs: Double DQN at 50 and 300 episodes, DQN at 300
auto: true               # the grid at 50 episodes with seeds=auto (seeds added until both claims are decided)
study: true              # the default Optuna study too, with its top trials confirmed on fresh seeds
