"""Learners: find the minimum-time path on the phase-plane grid."""

from topto.learners.base import Learner, LearnResult

__all__ = ["Learner", "LearnResult"]
