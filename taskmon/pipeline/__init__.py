"""The pipelines the command line and the demo call: fit, batch monitoring, evaluation, the models folder.

- :mod:`taskmon.pipeline.models`: the models folder ``taskmon fit`` writes (``write_models``, ``load_models``).
- :mod:`taskmon.pipeline.fit`: which trials each detector learns from, and :func:`~taskmon.pipeline.fit.fit_task`.
- :mod:`taskmon.pipeline.batch`: monitor a list of recorded trials and write their reports (``monitor_trials``).
- :mod:`taskmon.pipeline.evaluate`: metrics against the labels (:func:`~taskmon.pipeline.evaluate.evaluate_task`).

Diagnostics go to loggers under ``taskmon.pipeline``: notes at ``INFO``,
warnings at ``WARNING``, details at ``DEBUG``. Nothing here prints.
"""
