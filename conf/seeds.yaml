# Regenerate docs/seeds.md: the paper's grid with 100 seeds at 50 and 300 episodes and DQN at 300, each a
# python -m src.train sweep (a sweep already finished in the store is resumed, i.e. skipped), then the document:
#   python -m src.seeds [out=DIR] [mlflow.tracking_uri=URI]
defaults:
  - seeds_schema          # src/config/schema.py
  - mlflow: local
  - no_hydra_outputs
  - _self_

mlflow:
  experiment: seeds       # the experiment the sweeps go to and are read back from
out: null                 # null: the project's docs/; the document is OUT/seeds.md
