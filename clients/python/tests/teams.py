"""The paper's Table I team, shared by the server tests."""

from __future__ import annotations

import numpy as np

from clamp_planner import Anchor, Robot, Team

Q = np.diag([0.04, 0.04])


def table_one_team(**overrides) -> Team:
    fields = dict(
        robots=[
            Robot("r1", "leader", (0.0, 3.0), motion_noise=Q, control=(0.6, 0.8)),
            Robot("r2", "follower", (3.0, 5.0), motion_noise=Q),
            Robot("r3", "follower", (4.0, 2.0), motion_noise=Q),
        ],
        anchors=[Anchor("A", (0.0, 0.0))],
        covariance=np.diag([0.3, 0.2, 0.1, 0.15, 0.05, 0.25]),
        range=5.0,
    )
    fields.update(overrides)
    return Team(**fields)
