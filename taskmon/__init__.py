"""taskmon: execution monitoring for robot tasks."""
__version__ = "0.1.0"
