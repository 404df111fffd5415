"""The runtime monitor: the streaming loop, per-action fusion, offline replay of recorded trials."""

from taskmon.monitor.fusion import FusionConfig, fuse
from taskmon.monitor.monitor import FrameVerdict, Monitor
from taskmon.monitor.offline import monitor_trial

__all__ = ["FrameVerdict", "FusionConfig", "Monitor", "fuse", "monitor_trial"]
