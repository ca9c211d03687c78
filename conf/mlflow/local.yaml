# The MLflow store (every command) and experiment (train, report, the documents; an evaluation joins its job run's)
tracking_uri: null          # null: MLFLOW_TRACKING_URI if set, else sqlite:///./mlruns/mlflow.db (the working folder)
experiment: ddqn-stability
server_patience: ${oc.env:DDQN_STABILITY_SERVER_PATIENCE,300}  # s to wait for an unreachable tracking server or
                            # database, then stop (a rerun resumes); its default: $DDQN_STABILITY_SERVER_PATIENCE, else 300
