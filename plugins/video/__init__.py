"""Video failure classifiers with task knowledge (thesis chapters 5 and 6)."""
