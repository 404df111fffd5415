"""Shared per-frame features (the feature cache)."""

from taskmon.features.cache import Feature, FeatureCache, feature_class, feature_classes, installed_features

__all__ = ["Feature", "FeatureCache", "feature_class", "feature_classes", "installed_features"]
