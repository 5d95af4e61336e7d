"""Scale-out: the scenes of ``inspect --dataset`` and ``synth`` on a Ray cluster (the ``distributed`` extra)."""

from twinspect.distributed.executor import EXECUTORS, check_executor, ray_session, run_unordered

__all__ = ["EXECUTORS", "check_executor", "ray_session", "run_unordered"]
