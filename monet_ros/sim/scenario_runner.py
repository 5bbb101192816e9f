"""Scenarios one after another on the real-time car: reset, settle at neutral, run, judge.

ROS-free; the sim node's scenario mode steps it once per physics step. For each scenario the
car is reset at the start pose in the scenario's world (its own boxes), held at neutral for
``settle_s`` (the stack re-seeds its pose and plans to the goal meanwhile), then driven by the
caller's commands while sim/judge.ScenarioJudge scores every control period exactly as the
offline evaluator does; the scenario's clock starts on a camera frame, so the judged periods
are the frame periods. What happens is reported as Events for the node to publish.
"""
import math
from typing import Any, NamedTuple

from monet_ros.sim.episode import EpisodeConfig
from monet_ros.sim.evaluate import EvaluationResults, scenario_seed
from monet_ros.sim.judge import ScenarioJudge
from monet_ros.sim.realtime import NEUTRAL, RealtimeCar
from monet_ros.sim.tasks import TaskLabeler

SETTLE, RUN, DONE = 'settle', 'run', 'done'


class Event(NamedTuple):
    """Something the node publishes: kind 'reset', 'announce', 'start', 'result' or 'done'.

    'reset': the car stands at the start of scenario ``index`` (publish the start pose and the
    goal); 'announce': settling goes on (publish the start pose again, in case the first one
    met a scan from before the reset); 'start': the scenario's clock starts; 'result': it
    ended (``result`` is its ScenarioResult); 'done': every scenario ended.
    """

    kind: str
    index: int
    scenario: Any = None
    result: Any = None


def route_goal(scenario):
    """(x, y, yaw) of the route's last node, facing along its last segment.

    The topology-map node plans the shortest path from the car to one goal node; for the
    shipped scenarios that path is the scenario's route (test_scenario_runner checks it), so
    this is the goal the stack is given. The judged goal point lies on the way there.
    """
    points = scenario.route.points
    (x0, y0), (x1, y1) = points[-2], points[-1]
    return float(x1), float(y1), math.atan2(y1 - y0, x1 - x0)


class ScenarioRunner:
    """Runs ``scenarios`` (built sim.scenarios.Scenario objects) in order on one RealtimeCar.

    ``step(steering, throttle)`` advances one physics step (commands are replaced by neutral
    outside a run); ``invalid_action()`` ends a running scenario as the evaluator does for a
    non-finite command; ``events()`` returns what happened since the last call. Scenario ``k``
    seeds its sensor noise with evaluate.scenario_seed(seed, k), as the evaluator does.
    With ``wait=True`` the first scenario's settle time only starts counting at ``release()``
    (the node releases it once the stack is up).
    """

    def __init__(self, scenarios, *, cfg=None, seed=0, settle_s=2.0, announce_period_s=0.5,
                 record_labels=True, wait=False):
        self.scenarios = list(scenarios)
        if not self.scenarios:
            raise ValueError('no scenarios to run')
        if not settle_s >= 0 or not announce_period_s > 0:
            raise ValueError(f'settle_s must be >= 0 and announce_period_s > 0, got {settle_s} '
                             f'and {announce_period_s}')
        names = {sc.world.name for sc in self.scenarios}
        if len(names) != 1:
            raise ValueError(f'scenarios from several worlds: {sorted(names)}')
        self.cfg = cfg if cfg is not None else EpisodeConfig()
        self.seed = int(seed)
        self.record_labels = record_labels
        hz = self.cfg.physics_hz
        self._per_frame = self.cfg.substeps_per_control
        self._settle_steps = int(math.ceil(settle_s * hz - 1e-9))
        self._announce_steps = max(1, int(round(announce_period_s * hz)))
        self.results = []
        self.index = -1
        self.phase = None
        self.judge = None
        self._events = []
        self._phase_steps = 0
        self._since_announce = 0
        self.waiting = bool(wait)
        first = self.scenarios[0]
        self.car = RealtimeCar(first.world, start_pose=first.start_pose, cfg=self.cfg,
                               seed=scenario_seed(self.seed, 0))
        self._begin(0)

    # ----- what the node reads --------------------------------------------------------------
    @property
    def scenario(self):
        """The scenario now settling or running (the last one once done)."""
        return self.scenarios[min(self.index, len(self.scenarios) - 1)]

    @property
    def done(self):
        """Whether every scenario has ended."""
        return self.phase == DONE

    @property
    def run_time_s(self):
        """Time since the current scenario's clock started (0 while settling)."""
        return self._phase_steps / self.cfg.physics_hz if self.phase == RUN else 0.0

    def events(self):
        """Return and forget the events since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    def summary(self, *, policy='ros', wall_time_s=0.0):
        """Return the finished scenarios as evaluate's EvaluationResults (table, JSON)."""
        return EvaluationResults(world=self.scenarios[0].world.name, seed=self.seed,
                                 policy=policy, scenarios=list(self.results),
                                 wall_time_s=float(wall_time_s),
                                 sim_steps=sum(r.steps for r in self.results))

    # ----- stepping ----------------------------------------------------------------------
    def step(self, steering, throttle):
        """Advance one physics step; return the car's Tick."""
        if self.phase != RUN:
            steering, throttle = NEUTRAL
        tick = self.car.step(steering, throttle)
        if self.phase == SETTLE:
            self._settle_step(tick)
        elif self.phase == RUN:
            self._phase_steps += 1
            if self._phase_steps % self._per_frame == 0:
                # The end of a control period (a camera frame): judged as the evaluator does.
                outcome = self.judge.update(self.car.pose, collided=self.car.collided,
                                            time_s=self.run_time_s)
                if outcome is None:
                    self.judge.observe()
                else:
                    self._finish()
        return tick

    def _settle_step(self, tick):
        self._since_announce += 1
        if not self.waiting:
            self._phase_steps += 1
            if self._phase_steps >= self._settle_steps and tick.frame_due:
                self._start()
                return
        if self._since_announce >= self._announce_steps:
            self._since_announce = 0
            self._events.append(Event('announce', self.index, self.scenario))

    def release(self):
        """Let the first scenario's settle time start (see ``wait``)."""
        self.waiting = False

    def invalid_action(self):
        """End a running scenario as 'invalid_action' (a non-finite command arrived).

        Returns whether it ended one (outside a run the command is ignored).
        """
        if self.phase != RUN:
            return False
        self.judge.command(math.nan, math.nan)
        self._finish()
        return True

    # ----- phases --------------------------------------------------------------------------
    def _begin(self, index):
        sc = self.scenarios[index]
        if index > 0:
            self.car.reset(sc.world, start_pose=sc.start_pose,
                           seed=scenario_seed(self.seed, index))
        self.index = index
        self.phase = SETTLE
        self._phase_steps = 0
        self._since_announce = 0
        labeler = None
        if self.record_labels:
            labeler = TaskLabeler(sc.route, sc.world.road_graph(), sc.world.boxes,
                                  self.cfg.tasks)
        self.judge = ScenarioJudge.for_episode(sc, self.cfg, labeler=labeler)
        self._events.append(Event('reset', index, sc))
        if (not self.waiting and self._settle_steps == 0
                and self.car.steps % self._per_frame == 0):
            self._start()  # else at the next frame, so the judged periods are frame periods

    def _start(self):
        self.phase = RUN
        self._phase_steps = 0
        self.judge.observe()
        self._events.append(Event('start', self.index, self.scenario))

    def _finish(self):
        result = self.judge.result(pose=self.car.pose, time_s=self.run_time_s,
                                   distance_m=self.car.vehicle.distance)
        self.results.append(result)
        self._events.append(Event('result', self.index, self.scenario, result))
        if self.index + 1 < len(self.scenarios):
            self._begin(self.index + 1)
        else:
            self.phase = DONE
            self._events.append(Event('done', self.index))
