"""``SurveyState``: what one stage of ``solve_survey`` hands to the next.

The associations (a cross per detection), the crosses, the poses and the per-cross bookkeeping
(protected, the known cross each one is, its ceiling depth), the last bundle adjustment with
its graph, and the counters. The stages (survey.solve.stages) take a state and return a new one;
nothing is changed in place.

Crosses are numbered ``0..M-1``; ``compacted`` renumbers them when some lost every detection
(the protected ones stay).

Example:
    st = front_end(problem)            # survey.solve.stages
    st.det_lm, st.landmarks, st.poses  # (K,), (M, 3), (N, 3)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from survey.solve.ba import BAResult
from survey.solve.frontend import FrontendResult
from survey.solve.graph import Graph
from survey.solve.verify import compact


@dataclass(frozen=True, eq=False)
class SurveyState:
    """The survey between two stages. K detections, M crosses, N frames."""

    det_lm: np.ndarray  # (K,) cross of each detection, -1: not used
    landmarks: np.ndarray  # (M, 3) crosses (x, y, theta) in the survey's frame
    protected: np.ndarray  # (M,) bool: never dropped or merged away (known crosses)
    known_of: np.ndarray  # (M,) index into the known crosses (anchors / existing), -1: none
    depths: np.ndarray  # (M,) ceiling depth above the optical centre (NaN: no h_m)
    poses: np.ndarray  # (N, 3) T_world_robot per frame
    frontend: FrontendResult  # the association's result (initial values, loop closures)
    aligned: bool = False  # on the known crosses: their priors in the graph, first pose free
    graph: Graph | None = None  # the last bundle adjustment's graph
    ba: BAResult | None = None  # the last bundle adjustment
    rounds: int = 0  # bundle adjustments run
    iterations: int = 0  # their LM iterations
    verification: tuple = ()  # the verification's stats dict per round
    n_height_crosses: int = 0  # crosses the heights stage found off the reference ceiling
    calibration: object | None = None  # refine_calib: the RefinedCalibration
    covariances: object | None = None  # survey.solve.marginals.SurveyCovariances

    @property
    def m(self) -> int:
        """M: crosses."""
        return len(self.landmarks)

    def camera(self, given):
        """The camera of the solution: the refined one (refine_calib), else ``given``."""
        return given if self.calibration is None else self.calibration.camera

    def with_new_crosses(self, start_depth: float) -> "SurveyState":
        """known_of, protected and depths grown to len(landmarks) for crosses just added (not
        known, not protected, at ``start_depth``)."""
        grow = self.m - len(self.known_of)
        return replace(self, known_of=np.r_[self.known_of, np.full(grow, -1)],
                       protected=np.r_[self.protected, np.zeros(self.m - len(self.protected),
                                                                bool)],
                       depths=np.r_[self.depths, np.full(self.m - len(self.depths),
                                                         start_depth)])

    def compacted(self) -> "SurveyState":
        """Crosses without detections removed (protected ones kept), renumbered in order."""
        det_lm, lms, protected, old = compact(self.det_lm, self.landmarks, self.protected,
                                              self.protected.copy())
        return replace(self, det_lm=det_lm, landmarks=lms, protected=protected,
                       known_of=self.known_of[old], depths=self.depths[old])

    def at_solution(self) -> "SurveyState":
        """The graph with the depths of its solution (the start values of the last solve else)."""
        if self.ba is None or self.ba.depth is None:
            return self
        return replace(self, graph=replace(self.graph, depth=self.ba.depth.copy()))
