"""Symbolic expectations from the task YAML as a detector (entry point ``expectations``)."""

from taskmon_plugins.expectations.detector import ExpectationDetector

__all__ = ["ExpectationDetector"]
