"""``python -m src.reproduce``: regenerate the document of ``src.analysis.documents.reproduce``."""

from src.analysis.documents.reproduce import main

if __name__ == "__main__":
    main()
