"""Inspection: the whole online pipeline and the per-part verdicts (ok, a defect category of paper §3.2, unknown)."""

from twinspect.inspect.config import InspectConfig, VerdictConfig
from twinspect.inspect.pipeline import InspectionResult, Inspector
from twinspect.inspect.verdicts import VERDICTS, PartVerdict, Verdict, judge_parts, verdicts_to_annotations

__all__ = [
    "VERDICTS",
    "InspectConfig",
    "InspectionResult",
    "Inspector",
    "PartVerdict",
    "Verdict",
    "VerdictConfig",
    "judge_parts",
    "verdicts_to_annotations",
]
