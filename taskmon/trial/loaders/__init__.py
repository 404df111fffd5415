"""Loaders of other dataset layouts into the same :class:`~taskmon.trial.Trial`.

Importing this package registers every layout with
:mod:`taskmon.trial.layouts`.
"""
