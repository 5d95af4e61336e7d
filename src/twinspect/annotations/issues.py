"""One validation finding of the annotation format, and how a list of them becomes an error."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from twinspect.core.errors import AnnotationError

__all__ = ["ValidationIssue", "raise_if_issues"]


@dataclass(frozen=True)
class ValidationIssue:
    """A single thing wrong with an annotation or category file.

    Parameters
    ----------
    file : str
        Path of the offending file, as it was given.
    field : str
        Dotted path of the offending field inside the annotation (``"segmentation.size"``) or, when no
        annotation is concerned, inside the file (``"images[0].width"``, ``"parent"``).
    message : str
        What was expected and what came.
    annotation_id : int or None
        Id of the offending annotation, when there is one.
    """

    file: str
    field: str
    message: str
    annotation_id: int | None = None

    def __str__(self) -> str:
        where = f"annotation {self.annotation_id}: " if self.annotation_id is not None else ""
        return f"{self.file}: {where}{self.field}: {self.message}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"file", "annotation_id", "field", "message"}``."""
        return {
            "file": self.file,
            "annotation_id": self.annotation_id,
            "field": self.field,
            "message": self.message,
        }


def raise_if_issues(issues: Iterable[ValidationIssue]) -> None:
    """Raise :class:`AnnotationError` listing ``issues`` one per line, if there are any."""
    issues = list(issues)
    if not issues:
        return
    head = f"{len(issues)} validation error{'s' if len(issues) > 1 else ''}:\n" if len(issues) > 1 else ""
    raise AnnotationError(head + "\n".join(str(issue) for issue in issues))
