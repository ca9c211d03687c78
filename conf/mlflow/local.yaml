# The MLflow store (every command) and experiment (train, report, reproduce, beyond; an evaluation joins its job run's)
tracking_uri: null          # null: MLFLOW_TRACKING_URI if set, else sqlite:///./mlruns/mlflow.db (the working folder)
experiment: ddqn-stability
