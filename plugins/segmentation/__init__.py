"""Temporal action segmentation (MS-TCN, thesis chapter 5): outcome, human and robot actions."""
