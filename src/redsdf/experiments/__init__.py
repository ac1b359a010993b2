"""Experiments of the paper: the whole-body control of TIAGo++ (Table I, top)."""

from redsdf.experiments.wbc import WholeBodyExperimentConfig, run_and_report, run_experiment, summarise

__all__ = ["WholeBodyExperimentConfig", "run_and_report", "run_experiment", "summarise"]
