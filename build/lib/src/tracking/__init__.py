"""MLflow tracking for this project: the schema of its runs, the one run state machine, sweep identity."""
