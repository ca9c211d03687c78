# Regenerate docs/seeds_auto.md: seeds=auto's error rates by simulation, and seeds=auto replayed on random orders
# of the seeds of the paper's 100-seed grids at 50 and 300 episodes (read back from the store; python -m src.seeds
# trains them), with no training:
#   python -m src.seeds_auto [orders=200] [seed=0] [out=DIR] [mlflow.tracking_uri=URI]
defaults:
  - seeds_auto_schema     # src/config/schema.py
  - mlflow: local
  - no_hydra_outputs
  - _self_

mlflow:
  experiment: seeds       # the experiment the grids are read back from (python -m src.seeds writes them there)
out: null                 # null: the project's docs/; the document is OUT/seeds_auto.md
extra: []                 # overrides of the grids' sweeps, as python -m src.seeds's extra
orders: 200               # random orders of the 100 seeds that seeds=auto is replayed on
seed: 0                   # of the orders and the simulations
