"""Minimum-time ship path through a linear current (Zermelo's problem).

The ship of section 3.1 obeys Eq. 3, ``dx/dt = C (cos phi - y)``,
``dy/dt = C sin phi``: a constant speed ``C`` through water whose current
``u(y) = -C y`` runs along x. Pontryagin's conditions for minimum time give
the heading law (Bryson & Ho, section 2.7). With the Hamiltonian
``H = 1 + p_x C (cos phi - y) + p_y C sin phi``:

* ``dp_x/dt = -dH/dx = 0`` and ``dp_y/dt = -dH/dy = C p_x``;
* minimising H over phi gives ``(cos phi, sin phi) = -(p_x, p_y) / |p|``, so
  ``tan phi = p_y / p_x`` and ``d(tan phi)/dt = C`` (equivalently
  ``dphi/dt = C cos^2 phi``): the tangent of the heading grows linearly in time.

Because ``p_x`` is constant, ``cos phi`` keeps its sign; a ship that must go
left (start at x > 0, goal at the origin) uses the branch
``phi = pi + atan(s)`` with ``s = tan(phi_0) + C t``. Eq. 3 then integrates in
closed form in ``s`` (see :func:`state_at`), so every extremal is exact and the
only numerical step is *shooting* on the initial heading ``phi_0``: the optimal
path is the extremal that reaches the goal disc first. At the optimum the
transversality condition holds (the final heading points at the disc's centre),
which :func:`solve` reports as a check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from teleop.errors import ConfigError

__all__ = ["OptimalPath", "first_hit_time", "solve", "state_at"]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class OptimalPath:
    """The minimum-time extremal from a start to the goal disc."""

    time_s: float
    """Minimum time to reach the goal disc [s]."""
    phi0: float
    """Optimal initial heading [rad], in (pi/2, 3pi/2)."""
    t: np.ndarray
    """Sample times along the path [s], shape (n,)."""
    xy: np.ndarray
    """Positions along the path [km], shape (n, 2); the last one is on the disc."""
    heading: np.ndarray
    """Heading along the path [rad], shape (n,)."""
    transversality_rad: float
    """Angle between the final heading and the direction to the disc centre [rad]."""


def _asinh_integral(s: float) -> float:
    """``integral of sqrt(1 + s^2) ds`` = (s sqrt(1+s^2) + asinh s) / 2."""
    return 0.5 * (s * math.sqrt(1.0 + s * s) + math.asinh(s))


def state_at(t: float, phi0: float, start: tuple[float, float], speed: float) -> tuple[float, float, float]:
    """Closed-form position and heading on the extremal with initial heading phi0.

    Args:
        t: Time since the start [s], >= 0.
        phi0: Initial heading [rad], in (pi/2, 3pi/2) (leftward branch).
        start: Start position (x0, y0) [km].
        speed: Ship speed C [km/s]; the current is ``-C y`` along x.

    Returns:
        (x [km], y [km], phi [rad]) at time t.
    """
    x0, y0 = start
    s0 = math.tan(phi0)
    s = s0 + speed * t
    r0 = math.sqrt(1.0 + s0 * s0)
    r = math.sqrt(1.0 + s * s)
    # y: integral of sin(phi) ds with sin(phi) = -s / sqrt(1 + s^2).
    y = y0 - (r - r0)
    # x: integral of (cos(phi) - y(s)) ds with cos(phi) = -1 / sqrt(1 + s^2).
    x = (
        x0
        - (math.asinh(s) - math.asinh(s0))
        - (y0 + r0) * (s - s0)
        + (_asinh_integral(s) - _asinh_integral(s0))
    )
    return x, y, math.pi + math.atan(s)


def first_hit_time(
    phi0: float,
    start: tuple[float, float],
    speed: float,
    goal_radius: float,
    *,
    horizon_s: float = 3000.0,
    scan_s: float = 2.0,
) -> tuple[float, float]:
    """First time the extremal from phi0 enters the goal disc, and its closest approach.

    Scans the distance to the origin every ``scan_s`` seconds and refines the
    first crossing of ``goal_radius`` by bisection to 1e-9 s. The scan stops
    early once the ship is 2 km farther from the goal than at the start (such
    an extremal only curls away).

    Args:
        phi0: Initial heading [rad], in (pi/2, 3pi/2).
        start: Start position [km].
        speed: Ship speed C [km/s].
        goal_radius: Radius of the goal disc around the origin [km].
        horizon_s: Give up after this long [s].
        scan_s: Scan step [s]; small against the time to cross the disc.

    Returns:
        (hitting time [s] or inf, smallest scanned distance to the disc edge [km]).
    """

    def dist(t: float) -> float:
        x, y, _ = state_at(t, phi0, start, speed)
        return math.hypot(x, y) - goal_radius

    d0 = dist(0.0)
    if d0 <= 0.0:
        return 0.0, d0
    closest = d0
    t_prev = 0.0
    n = int(math.ceil(horizon_s / scan_s))
    for i in range(1, n + 1):
        t = i * scan_s
        d = dist(t)
        if d <= 0.0:
            lo, hi = t_prev, t
            while hi - lo > 1e-9:
                mid = 0.5 * (lo + hi)
                if dist(mid) <= 0.0:
                    hi = mid
                else:
                    lo = mid
            return hi, 0.0
        closest = min(closest, d)
        if d > d0 + 2.0:
            break
        t_prev = t
    return math.inf, closest


def _objective(phi0: float, start: tuple[float, float], speed: float, goal_radius: float) -> float:
    """Hitting time [s] of a hitting extremal, else 1e6 + closest approach [km].

    Unimodal around the optimum: outside the interval of headings that hit the
    disc it falls with the miss distance, inside it is the hitting time.
    """
    t, d = first_hit_time(phi0, start, speed, goal_radius)
    return t if math.isfinite(t) else 1e6 + d


def solve(
    start: tuple[float, float] = (3.66, -1.86),
    speed: float = 0.01,
    goal_radius: float = 0.1,
    *,
    n_scan: int = 181,
    n_samples: int = 400,
) -> OptimalPath:
    """Shoots on the initial heading for the minimum-time path to the goal disc.

    A scan of ``n_scan`` headings over (pi/2, 3pi/2) brackets the fastest
    extremal (or, if none of them hits the small disc, the closest miss);
    golden-section search on :func:`_objective` refines it to 1e-12 rad.

    Args:
        start: Start position (x0, y0) [km], with x0 > goal_radius.
        speed: Ship speed C [km/s].
        goal_radius: Goal disc radius [km].
        n_scan: Headings in the coarse scan.
        n_samples: Points returned along the path.

    Returns:
        The optimal path, its time and the transversality residual.

    Raises:
        ConfigError: If the start is not to the right of the goal disc (the
            leftward branch would not apply) or no extremal reaches the disc.
    """
    if not start[0] > goal_radius or speed <= 0.0 or goal_radius <= 0.0:
        raise ConfigError(
            f"zermelo: need start x > goal radius > 0 and speed > 0, got start={start}, "
            f"goal_radius={goal_radius}, speed={speed}"
        )
    eps = 1e-6
    grid = np.linspace(0.5 * math.pi + eps, 1.5 * math.pi - eps, n_scan)
    f = lambda p: _objective(p, start, speed, goal_radius)  # noqa: E731
    values = np.array([f(float(p)) for p in grid])
    i = int(np.argmin(values))
    lo = float(grid[max(i - 1, 0)])
    hi = float(grid[min(i + 1, n_scan - 1)])
    a = hi - _GOLDEN * (hi - lo)
    b = lo + _GOLDEN * (hi - lo)
    fa, fb = f(a), f(b)
    while hi - lo > 1e-12:
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - _GOLDEN * (hi - lo)
            fa = f(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + _GOLDEN * (hi - lo)
            fb = f(b)
    phi0 = 0.5 * (lo + hi)
    time_s = f(phi0)
    if not time_s < 1e6:
        raise ConfigError(f"zermelo: no extremal from {start} reaches the goal disc of radius {goal_radius}")
    ts = np.linspace(0.0, time_s, n_samples)
    pts = np.array([state_at(float(t), phi0, start, speed) for t in ts])
    xe, ye, he = pts[-1]
    to_centre = math.atan2(-ye, -xe)
    resid = abs(math.remainder(he - to_centre, 2.0 * math.pi))
    return OptimalPath(
        time_s=float(time_s),
        phi0=float(phi0),
        t=ts,
        xy=pts[:, :2].copy(),
        heading=pts[:, 2].copy(),
        transversality_rad=float(resid),
    )
