"""Inspection verdicts: one per assembly part (ok, a defect category of paper §3.2, or unknown)."""

from twinspect.inspect.pipeline import InspectConfig, InspectionResult, Inspector
from twinspect.inspect.verdicts import (
    VERDICTS,
    PartVerdict,
    Verdict,
    VerdictConfig,
    judge_parts,
    verdicts_to_annotations,
)

__all__ = [
    "InspectConfig",
    "InspectionResult",
    "Inspector",
    "VERDICTS", "PartVerdict", "Verdict", "VerdictConfig", "judge_parts", "verdicts_to_annotations"]
