"""Failure reports: the versioned JSON model and its renderings."""
