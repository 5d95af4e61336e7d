"""What the verdict rules ask for on demand, held by an :class:`~twinspect.inspect.Inspector` across frames.

The rules of :mod:`~twinspect.inspect.verdicts` call back for three things that cost too much to make for every
frame and follow from the model alone: shadow rays against the twin (the colour rule,
:mod:`~twinspect.inspect.shadows`), a bounded local refit of one part (the position rules), and the swap check's
twins with another part's shape in a place (:mod:`~twinspect.inspect.swaps`). :class:`JudgingAids` makes each
on first use and keeps it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose
from twinspect.inspect.config import InspectConfig
from twinspect.inspect.verdicts import PartVerdict
from twinspect.render.base import Render, Renderer

if TYPE_CHECKING:
    from twinspect.compare.comparison import Comparison
    from twinspect.compare.light import ShadowCaster
    from twinspect.inspect.unseen import UnseenFitter
    from twinspect.pose.local import LocalFit
    from twinspect.sensor.model import SensorModel

__all__ = ["JudgingAids"]


class JudgingAids:
    """Shadow rays, bounded refits and swap twins for one assembly, each made on first use.

    Parameters
    ----------
    model : TwinModel
    config : InspectConfig
    search_model : callable
        ``search_model() -> (model, renderer)``: the inspector's lighter copy of the model (made once), which the
        shadow rays and the swap twins use (neither needs the dense mesh).
    renderer : Renderer, optional
        The inspector's renderer of ``model``: parts out of sight are rendered alone with it and refitted
        (:mod:`~twinspect.inspect.unseen`; not without one).
    """

    def __init__(self, model: TwinModel, config: InspectConfig,
                 search_model: Callable[[], tuple[TwinModel, Renderer]], renderer: Renderer | None = None) -> None:
        self.model, self.config, self.renderer = model, config, renderer
        self._search_model = search_model
        self._shadows: ShadowCaster | None = None
        self._reach_mm: list[float] | None = None  # per part, half the way to the nearest part of its type
        self._up: np.ndarray | None = None  # the assembly's up in its frame (the dropped reading)
        self._placements: dict = {}  # the swap readings' placements of one part's shape in another's place
        self._renderers: dict[tuple[int, int], Renderer] = {}  # twins with another part's shape in a place

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
        self._shadows = None

    def occluder(self, pose: Pose) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """``occluded(points_cam, direction_cam)``: shadow rays against the twin at ``pose``."""

        def occluded(points_cam: np.ndarray, direction_cam: np.ndarray) -> np.ndarray:
            if self._shadows is None:
                from twinspect.compare.light import ShadowCaster

                self._shadows = ShadowCaster(self._search_model()[0])
            return self._shadows.occluded(points_cam, direction_cam, pose)

        return occluded

    def refitter(self, frame: RGBDFrame, pose: Pose, render: Render, sensor: SensorModel | None
                 ) -> Callable[[int], LocalFit | None] | None:
        """A local best-fit of one part on demand, bounded by the position rule's search distance (None without a
        sensor model)."""
        if sensor is None:
            return None
        from twinspect.pose.local import part_reach_mm, search_refitter

        if self._reach_mm is None:
            self._reach_mm = part_reach_mm(self.model)
        cfg = self.config
        return search_refitter(frame, self.model, render, pose, sensor, cfg.icp, cfg.local,
                               cfg.verdicts.position_search_mm, self._reach_mm, self.up)

    def unseen(self, frame: RGBDFrame, pose: Pose, sensor: SensorModel | None) -> UnseenFitter | None:
        """Renders a part alone and refits it (:class:`~twinspect.inspect.unseen.UnseenFitter`); None without a
        sensor model or a renderer."""
        if sensor is None or self.renderer is None:
            return None
        from twinspect.inspect.unseen import UnseenFitter
        from twinspect.pose.local import part_reach_mm

        if self._reach_mm is None:
            self._reach_mm = part_reach_mm(self.model)
        return UnseenFitter(frame, self.model, pose, sensor, self.config, self.renderer, self._reach_mm, self.up)

    def up(self) -> np.ndarray:
        """The assembly's up in its frame (:func:`~twinspect.cad.resting.resting_up`), found on first use."""
        if self._up is None:
            from twinspect.inspect.placing import resting_up

            self._up = resting_up(self.model)
        return self._up

    def resolve_swaps(self, frame: RGBDFrame, pose: Pose, render: Render, comparison: Comparison,
                      verdicts: list[PartVerdict]) -> list[PartVerdict]:
        """:func:`~twinspect.inspect.swaps.resolve_swaps` with this assembly's up, placements and twins."""
        from twinspect.inspect.swaps import may_hold_swaps, resolve_swaps

        if not may_hold_swaps(verdicts):
            return verdicts
        # the swapped twins from the lighter copy: depth agreement at twice the threshold does not need the dense
        # mesh, and each twin is a render of its own
        return resolve_swaps(frame, self._search_model()[0], pose, render, comparison, verdicts,
                             self.config.renderer, self.config.swaps, self._renderers, self.up(), self._placements)
