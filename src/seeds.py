"""``python -m src.seeds``: regenerate docs/seeds.md (``src.analysis.documents.seeds``)."""

from src.analysis.documents.seeds import main

if __name__ == "__main__":
    main()
