"""Loop-closure acceptance beyond the score: the Mahalanobis gate and the agreement of a
node's closures (issue 11)."""

from __future__ import annotations

import math

import numpy as np

from mbotd.geometry import Pose2
from mbotd.slam.loop_closure import Candidate, agreeing, estimate_sigmas, gate
from mbotd.slam.params import GraphParams
from mbotd.slam.scan_matcher import Match

# a corridor's match: sure across the axis (y), less along it (x)
_COV = np.diag([0.03 ** 2, 0.015 ** 2, math.radians(0.5) ** 2])


def _match(x: float, y: float = 0.0, theta: float = 0.0) -> Match:
    return Match(Pose2(x, y, theta), 0.9, _COV, 0.9, 3)


def test_a_slide_along_the_corridor_is_rejected_near_a_tie_and_accepted_after_a_long_path(
) -> None:
    p = GraphParams()
    guess = Pose2(2.0, 1.0, 0.1)
    slid = _match(2.0 + 0.2 * math.cos(0.1), 1.0 + 0.2 * math.sin(0.1), 0.1)
    # 0.3 m of path since the last tie: the estimate is sure to ~2 cm, the slide is 6 sigma
    assert gate(guess, slid, 0.3, p) > p.loop_gate_chi2
    # 20 m of path: odometry may have lost metres, 20 cm is nothing
    assert gate(guess, slid, 20.0, p) < 1.0
    # the right place, a few cm off, passes near the tie
    assert gate(guess, _match(2.03, 1.005, 0.1), 0.3, p) < p.loop_gate_chi2
    sxy, sth = estimate_sigmas(2.0, p)
    assert sxy == p.odometry_sigma_per_m * (2.0 + 2.0)
    assert sth == p.odometry_sigma_per_m * 2.0


def test_a_node_keeps_only_the_closures_that_agree_with_most_of_the_others() -> None:
    p = GraphParams()
    frames = [Pose2(0.0, 0.0, 0.0), Pose2(4.0, 0.0, 0.0), Pose2(8.0, 0.5, 0.02)]
    node = Pose2(5.0, 1.0, 0.3)

    def cand(frame: Pose2, dx: float, d: float = 0.3) -> Candidate:
        from mbotd.geometry import compose, relative

        local = relative(frame, compose(node, Pose2(dx, 0.0, 0.0)))
        return Candidate(frame, _match(local.x, local.y, local.theta), d)

    # three agree (within a cm), one has slid 30 cm along the robot's axis (pairs are
    # judged against both covariances and both estimate sigmas: wider than the gate)
    cands = [cand(frames[0], 0.0), cand(frames[1], 0.01), cand(frames[2], -0.005),
             cand(frames[1], 0.3)]
    assert agreeing(cands, p) == [True, True, True, False]
    # the same disagreement after a long path is within what the estimate can have lost
    far = [cand(frames[0], 0.0, 30.0), cand(frames[1], 0.3, 30.0)]
    assert agreeing(far, p) == [True, True]
    # two that disagree near a tie: nothing says which is right
    assert agreeing([cand(frames[0], 0.0), cand(frames[1], 0.3)], p) == [False, False]
    assert agreeing([cand(frames[0], 0.2)], p) == [True]
