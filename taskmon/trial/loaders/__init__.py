"""Loaders of other dataset layouts into the same :class:`~taskmon.trial.Trial`.

Importing this package registers every layout with
:mod:`taskmon.trial.layouts`: Bookshelf folders, ARMBench videos (their
layout is checked before plain clips) and FINO-Net/FAILURE clips. ROS bags
are converted with ``taskmon import-bag`` (:mod:`taskmon.trial.bags`)
rather than loaded in place, since reading a bag needs a topic mapping.
"""

from taskmon.trial.loaders import armbench, bookshelf, fino_net  # noqa: F401  (registration on import)
from taskmon.trial.loaders.armbench import load_armbench
from taskmon.trial.loaders.bookshelf import load_bookshelf
from taskmon.trial.loaders.fino_net import load_clip

__all__ = ["load_armbench", "load_bookshelf", "load_clip"]
