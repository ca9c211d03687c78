"""``python -m src.beyond``: regenerate the document of ``src.analysis.documents.beyond``."""

from src.analysis.documents.beyond import main

if __name__ == "__main__":
    main()
