"""Pose estimation: zero-shot initial pose, ICP refinement, pose files."""

from twinspect.pose.cloud import ICPTarget, prepare_target, visible_source
from twinspect.pose.initial import (
    InitialPoseConfig,
    InitialPoseResult,
    PoseCandidate,
    colour_distance,
    depth_score,
    estimate_initial_pose,
    global_hypotheses,
    plane_hypotheses,
)
from twinspect.pose.pose_file import read_pose_file
from twinspect.pose.refine import ICPConfig, ICPScale, RefineResult, refine_pose

__all__ = [
    "ICPConfig",
    "ICPScale",
    "ICPTarget",
    "InitialPoseConfig",
    "InitialPoseResult",
    "PoseCandidate",
    "RefineResult",
    "colour_distance",
    "depth_score",
    "estimate_initial_pose",
    "global_hypotheses",
    "plane_hypotheses",
    "prepare_target",
    "read_pose_file",
    "refine_pose",
    "visible_source",
]
