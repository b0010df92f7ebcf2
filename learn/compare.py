"""Kept for 0.1/0.2 callers: ``racer5 compare`` lives in :mod:`racer5.learn.experiments`
(experiments), :mod:`racer5.learn.metrics` and :mod:`racer5.learn.rendering`."""

from racer5.learn.experiments import Experiment, experiments, run_compare
from racer5.learn.rendering import figures, friction_markdown, results_markdown

__all__ = ["Experiment", "experiments", "figures", "friction_markdown", "results_markdown", "run_compare"]
