# Regenerate docs/beyond.md: paper-grid sweeps (300 and 500 episodes, DQN, Acrobot-v1) and two Optuna studies, each
# a python -m src.train command (a sweep or study already finished in the store is skipped), then the document:
#   python -m src.beyond ["extra=['seed=range(3)']"] ["study_extra=[...]"] [trials=40] [out=DIR] [mlflow.tracking_uri=URI]
defaults:
  - beyond_schema         # src/config/schema.py
  - mlflow: local
  - no_hydra_outputs
  - _self_

mlflow:
  experiment: beyond      # the grid sweeps' experiment; the studies go to ${mlflow.experiment}-study
out: null                 # null: the project's docs/; the document is OUT/beyond.md, its figures OUT/beyond/
extra: []                 # overrides added to every grid sweep, e.g. "extra=['seed=range(3)']"
study_extra: []           # overrides added to each study, e.g. "study_extra=['train.episodes=100']"
trials: 40                # trials of each Optuna study
random_episodes: 1000     # episodes of random play per env (the level a non-learning agent stays at)
