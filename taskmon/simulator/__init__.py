"""The built-in simulator: robot task executions with injected failures and exact ground truth.

``simulate_trial`` returns one :class:`~taskmon.trial.Trial` in memory;
``simulate_dataset`` writes native trial folders plus ``split.json``
(``taskmon simulate`` on the command line). See docs/simulator.md.
"""

from taskmon.simulator.dataset import SCENARIOS, simulate_dataset, simulate_trial, simulated_failures

__all__ = ["SCENARIOS", "simulate_dataset", "simulate_trial", "simulated_failures"]
