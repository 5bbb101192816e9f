"""The corridor rule: which sideways offset from the route passes what the scan sees ahead.

ROS-free (docs/control.md). Scan endpoints are given in route coordinates (arc length
``along``, signed ``lateral``, + = left; pure_pursuit.RouteFrame.project). For every candidate
offset ``d`` the car's rear axle is modelled as moving from its lateral ``e`` to ``d`` on a
smooth ramp of arc length, its body (``front_m`` ahead of and ``rear_m`` behind the axle,
``half_width_m`` either side) sweeping the lateral band between the ramp's values where the
bumpers pass each endpoint. An endpoint closer than ``margin_m`` to that band blocks ``d``
where the front bumper reaches it. Pure pursuit reaches an offset somewhere between a short and
a long ramp (``ramps``): a long one is the cautious model while moving away from a box, a short
one while moving back towards it, so an offset must be clear under each. The free gaps across
the corridor are the runs of offsets clear for the whole horizon; walls and boxes are endpoints
alike.

The choice maximises ``free length (capped at the horizon) - cost``, with the cost
``offset_weight * |d|`` (stay on the route), ``clearance_weight * (preferred_clearance_m -
clearance)`` when the nearest endpoint is closer than preferred (the middle of a narrow gap),
and ``switch_weight * |d - previous|`` (no flip-flop between two passes). So the route's own
line wins while it is clear; a box ahead moves the car to the clear gap nearest the route, and
with no gap the offset that drives farthest wins (the speed rule then stops before the hit).
"""
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OffsetChoice:
    """The chosen offset and what the rule saw."""

    offset: float           # m, + = left of the route
    free_m: float           # arc length clear at that offset, capped at the horizon
    clearance_m: float      # smallest lateral gap from the body band to an endpoint there
    centre_free_m: float    # arc length clear on the route's own line (offset 0)
    horizon_m: float        # the horizon used (shorter near the route's end)

    @property
    def blocked(self):
        """Whether the route's own line is blocked within the horizon."""
        return self.centre_free_m < self.horizon_m


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def candidate_offsets(max_offset_m, step_m):
    """Return the symmetric candidate offsets (n,), 0 among them."""
    if not max_offset_m >= 0 or not step_m > 0:
        raise ValueError('offsets: max_offset_m must be >= 0 and step_m > 0')
    n = int(round(max_offset_m / step_m))
    return np.linspace(-n * step_m, n * step_m, 2 * n + 1)


def choose_offset(along, lateral, *, s_car, lateral_car, offsets, horizon_m, half_width_m,
                  margin_m, front_m, rear_m, ramps=(0.8, 2.0), previous=0.0,
                  preferred_clearance_m=0.3, offset_weight=1.0, clearance_weight=3.0,
                  switch_weight=0.5, route_end=None):
    """Return the OffsetChoice for endpoints (``along``, ``lateral``) seen from ``s_car``.

    ``lateral_car`` is the rear axle's current lateral (m, + = left); ``offsets`` the candidate
    offsets (n,); ``ramps`` the ramp lengths (m) an offset must be clear under;
    ``route_end`` (arc length of the goal) shortens the horizon to the goal and ignores
    endpoints past it.
    """
    a = np.asarray(along, dtype=np.float64).ravel()
    lat = np.asarray(lateral, dtype=np.float64).ravel()
    if a.shape != lat.shape:
        raise ValueError(f'along {a.shape} and lateral {lat.shape} differ in shape')
    ramps = tuple(float(r) for r in ramps)
    if not (horizon_m > 0 and half_width_m > 0 and ramps and min(ramps) > 0):
        raise ValueError('corridor: horizon_m, half_width_m and every ramp must be > 0')
    d = np.asarray(offsets, dtype=np.float64).ravel()
    horizon = float(horizon_m)
    if route_end is not None:
        horizon = float(np.clip(route_end - s_car, 0.0, horizon))
    # Endpoints the body can still meet: not yet behind the rear bumper, the front bumper
    # reaching them within the horizon.
    keep = (a + rear_m >= s_car) & (a - front_m <= s_car + horizon)
    a, lat = a[keep], lat[keep]
    if a.size == 0 or horizon <= 0.0:
        cost = offset_weight * np.abs(d) + switch_weight * np.abs(d - previous)
        k = int(np.argmin(cost))
        return OffsetChoice(float(d[k]), horizon, np.inf, horizon, horizon)
    e = float(lateral_car)
    gap = None
    for ramp in ramps:
        # Rear-axle laterals when the front bumper (u_front) and the rear bumper (u_rear) pass
        # each endpoint: (n, 1) offsets x (1, K) endpoints -> (n, K).
        u_front = _smoothstep((a - front_m - s_car) / ramp)[None, :]
        u_rear = _smoothstep((a + rear_m - s_car) / ramp)[None, :]
        l_front = e + (d[:, None] - e) * u_front
        l_rear = e + (d[:, None] - e) * u_rear
        lo = np.minimum(l_front, l_rear) - half_width_m
        hi = np.maximum(l_front, l_rear) + half_width_m
        this = np.maximum(lo - lat[None, :], lat[None, :] - hi)   # < 0: inside the band
        gap = this if gap is None else np.minimum(gap, this)
    blocked = gap < margin_m
    reach = np.clip(a - front_m - s_car, 0.0, None)[None, :]  # rear-axle travel to the hit
    free = np.where(blocked, reach, np.inf).min(axis=1)
    free = np.minimum(free, horizon)
    clearance = gap.min(axis=1)
    cost = (offset_weight * np.abs(d)
            + clearance_weight * np.clip(preferred_clearance_m - clearance, 0.0, None)
            + switch_weight * np.abs(d - previous))
    k = int(np.argmax(free - cost))
    centre = int(np.argmin(np.abs(d)))
    return OffsetChoice(float(d[k]), float(free[k]), float(clearance[k]), float(free[centre]),
                        horizon)
