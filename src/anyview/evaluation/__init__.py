"""Closed-loop evaluation: rollouts of a policy from unseen viewpoints (SPEC §8)."""

from anyview.evaluation.runner import EvalConfig, evaluate

__all__ = ["EvalConfig", "evaluate"]
