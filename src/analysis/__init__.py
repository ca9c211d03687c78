"""The analysis layer: stability metrics, statistics, the report, figures and the generated documents.

It sits above ``src.sources``, ``src.tracking`` and ``src.engine``; nothing below it imports it.
"""
