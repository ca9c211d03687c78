tracking_uri: null          # null: MLFLOW_TRACKING_URI if set, else sqlite:///./mlruns/mlflow.db (the working folder)
experiment: ddqn-stability
log_curve_png: true         # the learning-curve figure of each run
log_agent: true             # the final online network (agent/state_dict.pt), for python -m src.evaluate
parent_run_id: null         # set by the Optuna sweeper: a trial's seed runs are children of its trial run
resume: true                # a multirun resumes the sweep run of the same command (finished jobs are skipped);
                            # false: a fresh replicate, a new sweep run that trains every job again
