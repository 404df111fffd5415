"""Symbolic expectations from the task YAML as a detector (entry point ``expectations``)."""

from .detector import ExpectationDetector

__all__ = ["ExpectationDetector"]
