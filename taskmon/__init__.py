"""taskmon: execution monitoring for robot tasks.

The names a user needs, importable from ``taskmon`` directly::

    import taskmon

    task = taskmon.load_task("bookshelf_place")          # a bundled task, or a YAML path
    trial = taskmon.load_trial("data/bookshelf/trial_0003")
    models = taskmon.load_models("models/bookshelf", task)
    report = taskmon.monitor_trial(task, models.detectors, trial)
    print(report.verdict, report.failed_action, report.onset)

Fitting and evaluating (the pipelines of ``taskmon fit`` / ``monitor`` / ``eval``, docs/pipeline.md)::

    fitted = taskmon.fit_task(task, "data/bookshelf", "models/bookshelf")
    evaluation = taskmon.evaluate_task(task, "data/bookshelf", fitted.folder, "eval")

Streaming on a robot: ``taskmon.Monitor(task, detectors, tracker).step(observation)``
per tick and ``finish()`` at the end. Everything else lives in the layer that
defines it (docs/architecture.md); nothing inside the package imports this
facade.
"""

from taskmon.common import FusionStrategy, Level, Verdict
from taskmon.detectors import Detector, Score, ScoreDetails, build_detectors
from taskmon.errors import TaskmonError
from taskmon.monitor import FrameVerdict, Monitor, monitor_trial
from taskmon.observation import ActionState, Observation
from taskmon.pipeline.batch import monitor_trials
from taskmon.pipeline.evaluate import evaluate_task
from taskmon.pipeline.fit import fit_task
from taskmon.pipeline.models import load_models
from taskmon.report.model import Report
from taskmon.task import TaskModel, load_task
from taskmon.trial import Trial, load_trial
from taskmon.version import __version__

__all__ = ["ActionState", "Detector", "FrameVerdict", "FusionStrategy", "Level", "Monitor", "Observation", "Report",
           "Score", "ScoreDetails", "TaskModel", "TaskmonError", "Trial", "Verdict", "__version__",
           "build_detectors", "evaluate_task", "fit_task", "load_models", "load_task", "load_trial", "monitor_trial",
           "monitor_trials"]
