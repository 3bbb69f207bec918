"""Reproducible experiments (the paper's synthetic study) shared by the CLI and scripts/."""

from .paper import USERS, PaperExperiment, run_paper_experiment

__all__ = ["PaperExperiment", "run_paper_experiment", "USERS"]
