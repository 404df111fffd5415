"""The taskmon version (its own module so that any layer can name it without importing the facade)."""

__version__ = "0.1.0"
