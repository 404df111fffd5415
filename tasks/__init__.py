"""Bundled task models (YAML). Found at run time with importlib.resources."""
