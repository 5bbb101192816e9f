"""How a scenario run ends: the closed-loop evaluator's outcome rules, in one class.

ROS-free. Both the offline evaluator (sim/evaluate.run_scenario) and the sim node's scenario
mode (sim/scenario_runner.py) judge with ``ScenarioJudge``, so a run through the ROS stack and an
offline run are scored by the same rules.
"""
from dataclasses import dataclass, field
import math
from typing import Dict

import numpy as np

from monet_ros.sim.tasks import TASKS

OUTCOMES = ('success', 'collision', 'off_route', 'timeout', 'invalid_action')


@dataclass
class ScenarioResult:
    """How one scenario ended, with its time, distance and the task labels it passed through."""

    name: str
    task: str
    outcome: str
    time_s: float
    distance_m: float
    progress_m: float
    goal_m: float
    max_deviation_m: float
    steps: int
    label_steps: Dict[str, int] = field(default_factory=dict)

    @property
    def success(self):
        """Whether the scenario succeeded."""
        return self.outcome == 'success'


class ScenarioJudge:
    """Follows one scenario's car along its route and says when and how the run ends.

    Call per control step, in this order: ``observe()`` (counts the task label at the route
    anchor), ``command(steering, throttle)`` (a non-finite command ends the run as
    ``invalid_action``), then, after the car has driven the step, ``update(pose, ...)``. After
    each step the checks run in a fixed order: ``collision``, ``off_route`` (farther than the
    scenario's ``max_route_deviation`` from the route), ``success`` (within ``goal_radius`` of
    the goal point and at most ``goal_radius`` short of the goal's arc length), ``timeout``.

    The route anchor moves within ``(s - progress_back_m, s + progress_ahead_m)`` per step, as
    episode.SimCar's does (the same EpisodeConfig defaults); ``labeler`` (a TaskLabeler, or
    None) turns the anchor into the task label counted per step.
    """

    def __init__(self, scenario, *, progress_back_m=0.5, progress_ahead_m=2.0, labeler=None):
        if progress_back_m < 0 or not progress_ahead_m > 0:
            raise ValueError('progress_back_m must be >= 0 and progress_ahead_m > 0')
        self.scenario = scenario
        self.progress_back_m = float(progress_back_m)
        self.progress_ahead_m = float(progress_ahead_m)
        self.labeler = labeler
        self.progress = scenario.route.nearest(np.asarray(scenario.start_pose)[:2],
                                               s_max=self.progress_ahead_m)
        self.max_deviation_m = 0.0
        self.steps = 0
        self.outcome = None
        self.label_steps = {t: 0 for t in TASKS}

    @classmethod
    def for_episode(cls, scenario, cfg, *, labeler=None):
        """Return a judge whose anchor window is the EpisodeConfig ``cfg``'s."""
        return cls(scenario, progress_back_m=cfg.progress_back_m,
                   progress_ahead_m=cfg.progress_ahead_m, labeler=labeler)

    @property
    def done(self):
        """Whether the run has ended."""
        return self.outcome is not None

    def observe(self):
        """Start a control step: count the task label at the current route anchor."""
        if self.labeler is not None:
            self.label_steps[self.labeler.label_at(self.progress.s)] += 1

    def command(self, steering, throttle):
        """Check the step's command; return 'invalid_action' (and end) if it is not finite."""
        if self.outcome is None and not (math.isfinite(steering) and math.isfinite(throttle)):
            self.outcome = 'invalid_action'
        return self.outcome

    def track(self, pose):
        """Move the route anchor to ``pose`` (within the window); return the projection."""
        s = self.progress.s
        self.progress = self.scenario.route.nearest(
            np.asarray(pose, dtype=float)[:2], s_min=s - self.progress_back_m,
            s_max=s + self.progress_ahead_m)
        return self.progress

    def update(self, pose, *, collided, time_s, progress=None):
        """Judge the end of a control step; return the outcome, or None while it goes on.

        ``pose`` (x, y, yaw) and ``time_s`` (since the scenario started) are the car's after the
        step; ``collided`` whether it hit something; ``progress`` the anchor projection when the
        caller already tracks it with the same window (SimCar does), else the judge tracks it.
        """
        if self.outcome is not None:
            return self.outcome
        sc, spec = self.scenario, self.scenario.spec
        self.steps += 1
        if progress is None:
            progress = self.track(pose)
        else:
            self.progress = progress
        deviation = progress.distance
        self.max_deviation_m = max(self.max_deviation_m, deviation)
        goal_dist = float(np.hypot(*(np.asarray(pose, dtype=float)[:2] - sc.goal_point)))
        if collided:
            self.outcome = 'collision'
        elif deviation > spec.max_route_deviation:
            self.outcome = 'off_route'
        elif goal_dist <= spec.goal_radius and progress.s >= sc.goal_s - spec.goal_radius:
            self.outcome = 'success'
        elif time_s >= sc.time_limit:
            self.outcome = 'timeout'
        return self.outcome

    def result(self, *, pose, time_s, distance_m):
        """Return the ended run's ScenarioResult: where the car stopped, how long, how far."""
        if self.outcome is None:
            raise ValueError(f'the run of {self.scenario.name!r} has no outcome yet')
        goal_left = float(np.hypot(*(np.asarray(pose, dtype=float)[:2]
                                     - self.scenario.goal_point)))
        return ScenarioResult(name=self.scenario.name, task=self.scenario.task,
                              outcome=self.outcome,
                              time_s=float(time_s), distance_m=float(distance_m),
                              progress_m=float(self.progress.s), goal_m=goal_left,
                              max_deviation_m=float(self.max_deviation_m), steps=self.steps,
                              label_steps={k: v for k, v in self.label_steps.items() if v})
