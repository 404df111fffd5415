"""The runtime monitor: observations, action tracking, fusion, reports."""
