"""Orchestration: the simulated test vehicle, replay with the Table 1 gate and mass estimators,
the ESP simulation and the reports.  Computes on DataFrames and dataclasses; CLI in ``pipelines.cli``."""
