# Regenerate docs/reproduction.md: the paper's grid and one variant per open detail, each a python -m src.train
# sweep (a sweep already finished in the store is resumed, i.e. skipped), then the document and its figures:
#   python -m src.reproduce ["extra=['seed=range(3)']"] [out=DIR] [mlflow.tracking_uri=URI]
defaults:
  - reproduce_schema      # src/config/schema.py
  - mlflow: local
  - no_hydra_outputs
  - _self_

mlflow:
  experiment: reproduction  # the experiment the sweeps go to and are read back from
out: null                 # null: the project's docs/; the document is OUT/reproduction.md, its figures OUT/reproduction/
extra: []                 # overrides added to every sweep, e.g. "extra=['seed=range(3)','train.episodes=4']"
