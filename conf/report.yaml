# The stability report of a sweep read back from MLflow, or of learning curves from another tool:
#   python -m src.report [sweep_id=ID] [out=DIR] [mlflow.experiment=NAME] [mlflow.tracking_uri=URI]
#   python -m src.report curves.csv=curves.csv [curves.r_min=0 curves.r_max=200]
# It writes OUT/report/ (report.md, setups.csv, figures) and prints report.md.
defaults:
  - report_schema         # src/config/schema.py
  - mlflow: local         # mlflow.tracking_uri and mlflow.experiment: the store and experiment the sweep is in
  - no_hydra_outputs
  - _self_

sweep_id: null            # null: the latest sweep of mlflow.experiment
out: .                    # the report goes to OUT/report/

curves:                   # learning curves from another tool, instead of a sweep
  csv: null               # a CSV with columns run_id, episode, return and any setup columns (an optional seed)
  r_min: 0.0              # the least and greatest return of an episode (eqs. 5 and 8)
  r_max: 200.0
