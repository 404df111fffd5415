"""Shared per-frame features (the feature cache)."""

from taskmon.features.cache import Feature, FeatureCache, feature_classes

__all__ = ["Feature", "FeatureCache", "feature_classes"]
