"""The planner on tracks: where remembering the ground and filtering the detections change a flight."""

import numpy as np

from era.controllers.registry import make_controller
from era.eval.config import BenchConfig
from era.eval.protocol import make_episode
from era.world.rollout import run_episode


def _high_start(max_steps: int, **options):
    """The planner (``options``) on an extreme-block episode started at 12 m over the traffic, its goal at 4 m:
    8 m below the UAV."""
    world, seed, kw = make_episode(BenchConfig(seed=8191, episodes=20), "extreme", 1)
    goal = np.array(kw["goal"], float).reshape(1, 3)
    goal[0, 2] = 4.0
    kw.update(start=np.array([[0.0, 0.0, 12.0]]), goal=goal, max_steps=max_steps)
    rec = run_episode(world, make_controller("planner", **options), seed, **kw)
    z = rec.positions.reshape(len(rec.positions), -1)[:, 2]
    engaged_high = np.asarray(rec.engaged).reshape(-1)[: len(z) - 1] & (z[1:] - 4.0 > 5.0)
    return rec, int(engaged_high.sum())


def test_a_goal_more_than_5_m_below_a_uav_flying_over_traffic_is_reached():
    """The raw list never shows a ground more than 5 m below, so its forecast puts it there: the goal
    looks underground and the planner hovers above it. On tracks the ground is out of reach until seen."""
    tracked, high = _high_start(1000)
    assert tracked.reached and high > 100  # a hundred engaged steps more than 5 m above the goal, then down
    raw, _ = _high_start(800, forecast="cv")
    assert not raw.reached
