"""The base of every detector's config model (the task YAML's ``detectors[i].config``).

A detector plugin subclasses :class:`DetectorConfig` and names it in its
``config_model`` class attribute; see docs/plugins.md for an example.
"""

from __future__ import annotations

from taskmon.features.config import PluginConfig


class DetectorConfig(PluginConfig):
    """Base of a detector plugin's config model: no settings; unknown keys are errors."""
