"""Curves in: other MLflow experiments, SB3 Monitor CSVs, TensorBoard files and CSV/parquet tables, each turned into
one curve table (``src.sources.curves``) that the analysis reads, whoever trained the runs; and the importers
that write such runs to MLflow (``src.sources.imports``).

It sits above ``src.tracking`` and ``src.config``; the analysis imports it, nothing below does.
"""
