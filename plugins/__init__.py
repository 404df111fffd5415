"""Detector plugins shipped with taskmon, one sub-package per family."""
