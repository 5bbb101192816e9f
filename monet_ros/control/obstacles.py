"""Time to collision from one LiDAR scan: the free distance in the car's swept corridor.

ROS-free (docs/control.md). The car is a rectangle ``half_width_m`` either side of its x axis
whose front bumper is ``front_m`` ahead of the scanner; driving on an arc of curvature
``curvature`` (1/m, + = left, REP-103), a beam hit lies in the swept corridor when its lateral
distance from the arc is at most ``half_width_m``. The free distance is the arc length to the
nearest such hit less ``front_m``; the time to collision is that distance over the speed.
"""
import math

import numpy as np


def free_distance(ranges, angles, *, curvature=0.0, half_width_m=0.15, front_m=0.38,
                  range_min=0.0, range_max=math.inf):
    """Return the arc length (m) the car may drive on ``curvature`` before it touches a hit.

    ``ranges`` and ``angles`` are the scan's beams in the scanner frame (x forward). Beams
    that are not finite or lie outside [range_min, range_max] (no return) are ignored. Hits
    behind the scanner or beyond a half turn of the arc are ignored. Returns math.inf when the
    corridor is clear and 0.0 when a hit is already at or inside the bumper.
    """
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if r.shape != a.shape:
        raise ValueError(f'ranges {r.shape} and angles {a.shape} differ in shape')
    ok = np.isfinite(r) & (r >= range_min) & (r <= range_max) & (r > 0)
    x = r[ok] * np.cos(a[ok])
    y = r[ok] * np.sin(a[ok])
    k = float(curvature)
    if abs(k) < 1e-6:
        hit = (x > 0) & (np.abs(y) <= half_width_m)
        if not hit.any():
            return math.inf
        return max(0.0, float(x[hit].min()) - front_m)
    # Arc about the centre (0, 1/k): lateral offset = distance to the centre less the radius,
    # arc length = radius times the angle swept from the car to the hit.
    radius = 1.0 / k
    dist_to_centre = np.hypot(x, y - radius)
    lateral = np.abs(dist_to_centre - abs(radius))
    swept = np.arctan2(x, np.sign(radius) * (radius - y))
    hit = (lateral <= half_width_m) & (swept > 0) & (swept <= math.pi)
    if not hit.any():
        return math.inf
    return max(0.0, float((abs(radius) * swept[hit]).min()) - front_m)


def time_to_collision(ranges, angles, speed_mps, **corridor):
    """Return the seconds until the car, at ``speed_mps`` forward, reaches the nearest hit.

    ``corridor`` takes free_distance's keywords (curvature, half_width_m, front_m, range_min,
    range_max). math.inf when the corridor is clear or the car is not moving forward; 0.0
    when a hit is already at the bumper.
    """
    distance = free_distance(ranges, angles, **corridor)
    if distance == 0.0:
        return 0.0
    if not speed_mps > 1e-3 or math.isinf(distance):
        return math.inf
    return distance / float(speed_mps)
