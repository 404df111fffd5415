"""Trials: recorded executions of a task, and their readers and writers."""

from taskmon.trial.layouts import find_trials, load_trial, load_trials
from taskmon.trial.native import read_trial, write_trial
from taskmon.trial.trial import FrameSource, Labels, Stream, Trial, action_segments, resample_latest

__all__ = ["FrameSource", "Labels", "Stream", "Trial", "action_segments", "find_trials", "load_trial",
           "load_trials", "read_trial", "resample_latest", "write_trial"]
