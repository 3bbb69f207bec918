"""Soft silhouette rendering of the hand model and scoring against observed masks."""

from .primitives import Primitives, project_primitives
from .score import Target, prepare_target, silhouette_energy, silhouette_loss, silhouette_scores
from .soft import hard_silhouettes, soft_mask, soft_silhouettes

__all__ = [
           "Primitives",
           "hard_silhouettes",
           "Target",
           "prepare_target",
           "project_primitives",
           "silhouette_energy",
           "silhouette_loss",
           "silhouette_scores",
           "soft_mask",
           "soft_silhouettes",
]
