"""Evaluation: defect masks and verdicts against ground truth (paper Table 1), pose errors (ADD, BOP metrics)."""

from twinspect.evaluate.pose_metrics import (
    add,
    adds,
    rotation_error_deg,
    rotation_error_frobenius,
    success_rates,
    summarize,
    translation_error_mm,
)

__all__ = [
    "add",
    "adds",
    "rotation_error_deg",
    "rotation_error_frobenius",
    "success_rates",
    "summarize",
    "translation_error_mm",
]
