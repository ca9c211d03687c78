"""Generators of the documents under docs/, each rerunning its sweeps and reading them back from MLflow."""
