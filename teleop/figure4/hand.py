"""The scripted hand: a person's mouse on the peg task, for ``teleop figure4``.

It sees what the page shows (the observation and the bars, the actor's
kinematic prediction) and knows the hidden target slot, as a person does; it
writes only the :class:`teleop.supervisors.MouseSupervisor`'s public methods.
Routes, noise and when it steps in: docs/figure4.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from teleop.errors import ConfigError, check_number
from teleop.supervisors import MouseSupervisor
from teleop.tasks.peg import SLOTS, Observation, PegGeometry

__all__ = ["MODES", "Correction", "HandConfig", "Route", "ScriptedHand", "approach_route", "carry_route"]


@dataclass(frozen=True)
class HandConfig:
    """How the scripted hand moves the mouse: a person's speeds, delays, routes, noise and judgement."""

    # -- speeds -----------------------------------------------------------------------
    speed: float = 0.10
    """Speed of a demonstration along open stretches of a route [m/s]: careful, so that
    every tile the actor will drive through gets several supervised updates."""
    slow_speed: float = 0.05
    """Speed down onto the peg, off the stand and into the slot [m/s]."""
    lift_speed: float = 0.10
    """Speed of the lift after its first 2 cm [m/s]."""
    correction_speed: float = 0.15
    """Speed of a correction along open stretches: a person corrects briskly [m/s]."""
    gain: float = 4.0
    """The gain the hand expects of the inbox, from target error to velocity [1/s]
    (``MouseSupervisor``'s default): the cursor leads the gripper by speed / gain."""
    # -- timing and noise ---------------------------------------------------------------
    reaction: tuple[float, float] = (0.25, 0.45)
    """A person's reaction delay, drawn uniformly from this range for every decision [s]."""
    min_drag: float = 0.4
    """A drag lasts at least this long: a person's shortest deliberate move [s]."""
    patience: float = 0.3
    """Extra wait before pressing a grip key for the actor (close at the peg, open in the slot) [s]."""
    wobble: float = 0.003
    """Standard deviation of the hand's slow wobble around the route [m]."""
    wobble_time: float = 0.5
    """Correlation time of the wobble [s]."""
    route_jitter: float = 0.006
    """Standard deviation of each demonstration's shift of the first turn after the fork [m]."""
    level_jitter: float = 0.008
    """Standard deviation of each demonstration's shift in height of the start of a route's
    level run; the run then narrows to the slot's height at the stand-off [m]."""
    # -- the routes ---------------------------------------------------------------------
    above: float = 0.06
    """Approach height above the peg's centre before going down onto it [m]."""
    close_above: float = 0.012
    """Press close this far above the grasp height on the way down [m]."""
    lift: float = 0.07
    """Lift of the peg above its rest before the routes part (the fork) [m]."""
    insert_depth: float = 0.037
    """Depth of the peg's tip past the board's face before opening [m]."""
    release_depth: float = 0.028
    """Least depth at which the hand opens once the gripper can go no further: the page
    says the peg is in (``PegConfig.success_depth``, 2.5 cm) [m]."""
    # -- judging the bars ---------------------------------------------------------------
    off_route: float = 0.012
    """Bars farther than this from the hand's route are trouble [m]: inside the band where
    the actor's learned grip still holds the peg (about 1.5 cm either side)."""
    slow_ratio: float = 0.3
    """Bars that advance along the route less than this share of the hand's own advance
    in the same second are trouble (the actor is too slow or stalls)."""
    on_route: float = 0.006
    """A correction lets go once the gripper is this close to the route and the bars are
    no trouble [m]."""
    clear: float = 0.025
    """... and, with the peg held, this far from every other slot's route: past the fork,
    where the routes still share tiles [m]."""

    def __post_init__(self) -> None:
        w = "hand: "
        for name in ("speed", "slow_speed", "lift_speed", "correction_speed", "gain", "wobble_time",
                     "off_route", "on_route", "min_drag"):
            check_number(name, getattr(self, name), positive=True, where=w)
        for name in ("wobble", "route_jitter", "level_jitter", "clear", "above", "lift", "close_above",
                     "insert_depth", "release_depth", "patience"):
            check_number(name, getattr(self, name), lo=0, where=w)
        check_number("slow_ratio", self.slow_ratio, lo=0, hi=1, where=w)
        if not (isinstance(self.reaction, (tuple, list)) and len(self.reaction) == 2):
            raise ConfigError(f"hand: reaction must be a range (low, high) [s], got {self.reaction!r}")
        check_number("reaction", self.reaction[0], lo=0, where=w)
        check_number("reaction", self.reaction[1], lo=self.reaction[0], where=w)


class Route:
    """A polyline in the arm's plane with a speed per segment.

    Args:
        points: Vertices, (n, 2) [m], n >= 2.
        speeds: Speed along each segment, (n - 1,) [m/s].
    """

    def __init__(self, points: np.ndarray, speeds: np.ndarray) -> None:
        self.points = np.asarray(points, dtype=float).reshape(-1, 2)
        self.speeds = np.asarray(speeds, dtype=float).reshape(-1)
        if len(self.points) < 2 or len(self.speeds) != len(self.points) - 1:
            raise ConfigError(f"a route needs n >= 2 points and n - 1 speeds, got {len(self.points)} and "
                              f"{len(self.speeds)}")
        seg = np.diff(self.points, axis=0)
        self._seg = seg
        self._len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate(([0.0], np.cumsum(self._len)))

    @property
    def length(self) -> float:
        """Total length [m]."""
        return float(self.cum[-1])

    @property
    def end(self) -> np.ndarray:
        return self.points[-1]

    def point(self, s: float) -> np.ndarray:
        """The point at arc length ``s`` [m] (clamped to the route)."""
        s = min(max(float(s), 0.0), self.length)
        i = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self._len) - 1)
        f = 0.0 if self._len[i] == 0 else (s - self.cum[i]) / self._len[i]
        return self.points[i] + f * self._seg[i]

    def speed_at(self, s: float) -> float:
        """The speed of the segment at arc length ``s`` [m/s]."""
        i = min(max(int(np.searchsorted(self.cum, s, side="right")) - 1, 0), len(self._len) - 1)
        return float(self.speeds[i])

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length of the nearest route point and the distance to it, for points (m, 2) -> (m,), (m,)."""
        p = np.asarray(p, dtype=float).reshape(-1, 2)
        a = self.points[:-1]
        L2 = np.maximum(self._len**2, 1e-18)
        t = np.clip(((p[:, None, :] - a[None]) * self._seg[None]).sum(-1) / L2[None], 0.0, 1.0)  # (m, n-1)
        near = a[None] + t[..., None] * self._seg[None]
        d = np.hypot(*(p[:, None, :] - near).transpose(2, 0, 1))
        i = np.argmin(d, axis=1)
        rows = np.arange(len(p))
        return self.cum[i] + t[rows, i] * self._len[i], d[rows, i]


def approach_route(geometry: PegGeometry, start: np.ndarray, peg_xz: np.ndarray, config: HandConfig) -> Route:
    """From where the gripper is to above the peg, then down onto its centre."""
    hover = peg_xz + [0.0, config.above]
    pts = [start, hover, peg_xz]
    speeds = [config.speed, config.slow_speed]
    if start[1] < hover[1] - 0.01 and abs(start[0] - hover[0]) > 0.02:
        pts.insert(1, np.array([start[0], hover[1]]))  # low beside the stand: up first
        speeds.insert(0, config.speed)
    return Route(np.array(pts), np.array(speeds))


# Each slot's way from the top of the lift (the fork) to the start of its level
# run into the slot, as offsets from the fork [m]; None: the slot's own height.
# The three fan out at once, about 65 degrees apart (on up, right and up, down
# as steeply as the stand allows), so that 4-6 cm after the fork they are 4-7 cm
# apart, more than a CMAC tile (3 cm): the actor learns three routes, not their
# average, and a correction can move it from one to another.
_FAN: dict[str, tuple[tuple[float, float | None], ...]] = {
    "upper": ((0.0, 0.07), (0.06, None)),
    "middle": ((0.06, None),),
    "lower": ((0.03, -0.03), (0.06, -0.055), (0.12, -0.065), (0.16, None)),
}


def carry_route(geometry: PegGeometry, grasp: np.ndarray, slot: str, sag: float, config: HandConfig,
                rng: np.random.Generator | None = None) -> Route:
    """The hand's route for a held peg: up off the stand, then the slot's own way to the board.

    After the lift the three routes part at once, each turning toward its own
    slot's height, then run level into the slot: the actor can learn three
    routes that a brief correction can switch between, instead of one shared
    line whose end it would have to guess.

    Args:
        geometry: Board and slots.
        grasp: Where the gripper holds the peg on its stand, (2,) [m].
        slot: The target slot.
        sag: Peg tip height minus gripper height while held [m].
        config: The hand's speeds and distances.
        rng: Shifts the first turn of the fan by ``route_jitter`` (a person never
            drags the same line twice) and the level run's start in height.
    """
    grasp = np.asarray(grasp, dtype=float)
    fork = grasp + [0.0, config.lift]
    z = geometry.slot_z[slot] - sag
    standoff_x = geometry.wall_x - geometry.peg_half_length - 0.03
    end_x = geometry.wall_x - geometry.peg_half_length + config.insert_depth
    via = [np.array([fork[0] + dx, z if dz is None else fork[1] + dz]) for dx, dz in _FAN[slot]]
    level = via.pop()  # where the level run starts
    if rng is not None:
        # The first turn shifts anywhere, the level run's start in height only: the run
        # then narrows to the slot's height at the stand-off, a funnel that teaches the
        # actor to come back to that height from either side.
        if via and config.route_jitter > 0:
            via[0] = via[0] + rng.normal(0.0, config.route_jitter, 2)
        if config.level_jitter > 0:
            level = level + [0.0, rng.normal(0.0, config.level_jitter)]
    pts = [grasp, grasp + [0.0, 0.02], fork, *via, level, [standoff_x, z], [end_x, z]]
    speeds = [config.slow_speed, config.lift_speed] + [config.speed] * (len(pts) - 4) + [config.slow_speed]
    return Route(np.array(pts, dtype=float), np.array(speeds))


def _ar1(rng: np.random.Generator, w: np.ndarray, sigma: float, rho: float) -> np.ndarray:
    """One step of a first-order autoregressive wobble with stationary std ``sigma``."""
    return rho * w + math.sqrt(1.0 - rho * rho) * sigma * rng.standard_normal(2)


@dataclass
class Correction:
    """One drag of the hand in a trial the actor was driving."""

    start_t: float
    """Trial time at which the drag began [s]."""
    held: bool
    """The peg was held when the hand stepped in (a correction of the transport)."""
    reason: str
    """What the hand saw: off route, slow, stall, wrong slot."""
    heading_before: str | None
    """The slot the actor's predicted path headed for when the hand stepped in (held peg)."""
    end_t: float | None = None
    """Trial time of the release [s]; None while dragging."""
    heading_after: str | None = None
    """The slot the actor's predicted path headed for right after the release."""


MODES = ("demonstrate", "supervise", "scenario")
"""What the hand does in a trial (see :class:`ScriptedHand`)."""


class ScriptedHand:
    """A person at the mouse, scripted: drags with human timing, grip presses as commands.

    The hand sees what the browser shows (the scene, i.e. the observation, and
    the bars, the actor's predicted path) and acts only by calling the mouse
    inbox's public methods, at most once per control step (viser sends drag
    updates at about 20 Hz). It knows the target slot; the actor does not.

    Modes, per trial:

    * ``"demonstrate"``: drag the whole trial along the hand's routes.
    * ``"supervise"``: let the actor drive; step in (after a reaction delay)
      when the bars leave the hand's route, advance too slowly, would reach the
      board off the slot's opening or head for a wrong slot, or the arm stalls;
      let go once the arm and the bars are back on the route. Press close at
      the peg, open in the slot, if the actor does not.
    * ``"scenario"``: as supervise until the peg is held; then the first
      trouble gets one correction, and after its release the hand touches
      nothing more.

    Args:
        mouse: The session's supervisor, the browser's inbox.
        geometry: Board, slots and stand, as the person sees them.
        predict: The bars: learner state (3,) and horizon [steps] -> predicted
            gripper positions (H, 2) [m] (``Session.predict_from``).
        config: Speeds, delays, distances and noise.
        rng: The hand's own noise and delays.
        control_dt: The control period [s]: the hand acts once per step.
        heading_s: Horizon of the prediction a heading is read from [s]; the bars
            show its first second.
        client_id: The browser id the drags carry.
    """

    def __init__(self, mouse: MouseSupervisor, geometry: PegGeometry,
                 predict: Callable[[np.ndarray, int], np.ndarray], config: HandConfig,
                 rng: np.random.Generator, *, control_dt: float, heading_s: float = 3.0,
                 client_id: int = 1) -> None:
        self.mouse = mouse
        self.geometry = geometry
        self.predict = predict
        self.config = config
        self.rng = rng
        self.dt = float(control_dt)
        self.client_id = client_id
        self._rho = math.exp(-self.dt / config.wobble_time)
        self.bar_steps = max(1, round(1.0 / self.dt))
        # Largest tip height error that still enters an opening, with the lead-in's help.
        self._aim = min(geometry.slot_half_height.values()) - geometry.peg_half_width + 0.002
        self.heading_s = float(heading_s)
        rest = np.array([geometry.rest[0], geometry.rest[2]])
        self._nominal = {slot: carry_route(geometry, rest, slot, 0.0, config) for slot in SLOTS}
        self.begin_trial("upper", "supervise", None)

    # -- trial edges -------------------------------------------------------------
    def begin_trial(self, slot: str, mode: str, obs: Observation | None) -> None:
        """A new trial aimed at ``slot``; ``obs`` is its first observation (home, peg on its stand)."""
        if mode not in MODES:
            raise ConfigError(f"hand mode must be one of {', '.join(MODES)}, got {mode!r}")
        self.slot, self.mode = slot, mode
        self.t = 0.0
        self.dragging = False
        self.drag_t = 0.0
        self.worry = 0.0
        self.grip_wait = 0.0
        self.react = self.reaction_delay()
        self.pressed: str | None = None
        self.corrections: list[Correction] = []
        self.scenario_done = False
        self._wobble = np.zeros(2)
        self._track: list[np.ndarray] = []
        self._approach: Route | None = None
        self._carry: Route | None = None
        self._plain: dict[str, Route] = {}
        self._grasp: np.ndarray | None = None
        self._sag0 = 0.0
        self._retract = False
        self._aim_dz = 0.0
        if obs is not None:
            peg = np.array([obs.peg_pos[0], obs.peg_pos[2]])
            self._grasp = peg
            self._approach = approach_route(self.geometry, np.asarray(obs.gripper_xz, float), peg, self.config)

    def end_trial(self) -> None:
        """The trial ended: the person lets go of the mouse."""
        if self.dragging:
            self.mouse.end_drag(self.client_id)
            self.dragging = False

    def reaction_delay(self) -> float:
        """A fresh reaction delay [s], drawn from ``config.reaction``."""
        lo, hi = self.config.reaction
        return float(self.rng.uniform(lo, hi))

    # -- what the person wants -------------------------------------------------------
    def _routes(self, obs: Observation) -> tuple[Route, Route] | None:
        """The route the hand drags along from here and the plain one it judges the bars by,
        or None (nothing to do: the peg is in its slot, or beyond this hand's help)."""
        if obs.held:
            if self._carry is None:
                sag = float(obs.peg_tip[2] - obs.gripper_xz[1])
                grasp = self._grasp if self._grasp is not None else np.asarray(obs.gripper_xz, float)
                self._sag0 = sag
                self._carry = carry_route(self.geometry, grasp, self.slot, sag, self.config, self.rng)
                self._plain = {s: carry_route(self.geometry, grasp, s, sag, self.config) for s in SLOTS}
            return self._carry, self._plain[self.slot]
        if self._in_target(obs):
            return None
        peg = np.array([obs.peg_pos[0], obs.peg_pos[2]])
        rest = self.geometry.rest
        if abs(peg[0] - rest[0]) > 0.04 or abs(peg[1] - rest[2]) > 0.01:
            return None  # on the floor or stuck part-way: beyond this hand
        if self._approach is None or np.hypot(*(self._approach.end - peg)) > 0.003:
            self._grasp = peg
            self._approach = approach_route(self.geometry, np.asarray(obs.gripper_xz, float), peg, self.config)
            self._carry = None
            self.pressed = None  # the peg was put down: a new grasp
        return self._approach, self._approach

    def _in_target(self, obs: Observation) -> bool:
        g = self.geometry
        return g.depth(float(obs.peg_tip[0])) > 0 and g.slot_at(float(obs.peg_tip[2])) == self.slot

    def _deep(self, obs: Observation) -> bool:
        """The peg is as deep in the target slot as the hand pushes it (less a few millimetres),
        or the gripper is at the route's end with the peg in far enough to let go (it may
        have slid back in the fingers)."""
        if not self._in_target(obs):
            return False
        depth = self.geometry.depth(float(obs.peg_tip[0]))
        if depth >= self.config.insert_depth - 0.004:
            return True
        route = self._plain.get(self.slot)
        return (route is not None and depth >= self.config.release_depth
                and float(obs.gripper_xz[0]) >= route.end[0] - 0.004)

    def heading(self, obs: Observation) -> str | None:
        """The slot the actor's predicted path heads for with the peg held, or None (not held, or not clear)."""
        if not obs.held:
            return None
        tip = np.asarray(obs.peg_tip, float)[[0, 2]] - np.asarray(obs.gripper_xz, float)
        return self.predicted_slot(obs.s, tip)

    def predicted_slot(self, s: np.ndarray, tip_offset: np.ndarray, *, horizon_s: float | None = None) -> str | None:
        """The slot the actor alone heads for from learner state ``s`` with a held peg, or None.

        Where its prediction over ``heading_s`` reaches the board (or ends near
        it), the slot there (:meth:`PegGeometry.heading_slot`); else, once it has
        left the lift, the slot whose route it runs nearest to.

        Args:
            s: Learner state (x, z, held) (3,).
            tip_offset: Peg tip minus gripper position in (x, z), (2,) [m].
            horizon_s: The prediction's length [s]; None: ``heading_s``.
        """
        horizon = self.heading_s if horizon_s is None else horizon_s
        path = self.predict(np.asarray(s, dtype=float), max(1, round(horizon / self.dt)))
        slot = self.geometry.heading_slot(path, tip_offset)
        if slot is not None:
            return slot
        routes = self._plain or self._nominal
        fork = routes[SLOTS[0]].points[2]
        beyond = path[np.hypot(path[:, 0] - fork[0], path[:, 1] - fork[1]) > 0.03]
        if len(beyond) == 0:
            return None
        dist = {name: float(r.project(beyond)[1].mean()) for name, r in routes.items()}
        return min(dist, key=dist.get)

    def trouble(self, obs: Observation, route: Route) -> str | None:
        """What is wrong with the actor's proposal, as the person sees it, or None.

        Args:
            obs: What the scene shows.
            route: The route the hand judges by.
        """
        cfg = self.config
        g = np.asarray(obs.gripper_xz, float)
        bars = self.predict(obs.s, self.bar_steps)
        s_now, _ = route.project(g[None])
        s_bars, d_bars = route.project(bars)
        own = min(route.speed_at(float(s_now[0])) * self.bar_steps * self.dt, route.length - float(s_now[0]))
        if float(d_bars.max()) > cfg.off_route:
            return "off route"
        if own > 0.01 and float(s_bars[-1] - s_now[0]) < cfg.slow_ratio * own:
            return "slow"
        n = self.bar_steps
        if own > 0.01 and len(self._track) > n and float(np.hypot(*(g - self._track[-n - 1]))) < 0.005:
            return "stall"  # pushing against something the kinematic bars cannot see
        if obs.held:
            geo = self.geometry
            tip = bars + (np.asarray(obs.peg_tip, float)[[0, 2]] - g)
            at_face = tip[:, 0] >= geo.wall_x - 0.003
            if at_face.any() and abs(tip[int(np.argmax(at_face)), 1] - geo.slot_z[self.slot]) > self._aim:
                return "off the opening"
            h = self.heading(obs)
            if h is not None and h != self.slot:
                return "wrong slot"
        return None

    def _back_on_route(self, obs: Observation, route: Route) -> bool:
        """The arm is on the route and the bars follow it: a person lets go here."""
        cfg = self.config
        g = np.asarray(obs.gripper_xz, float)
        _, d_now = route.project(g[None])
        if float(d_now[0]) > cfg.on_route:
            return False
        if obs.held and self._plain:
            others = [r for slot, r in self._plain.items() if slot != self.slot]
            if min(float(r.project(g[None])[1][0]) for r in others) < cfg.clear:
                return False
        return self.trouble(obs, route) is None

    # -- writing the inbox --------------------------------------------------------------
    def _drag(self, obs: Observation, route: Route) -> None:
        """Begin or go on dragging: the cursor leads the gripper along the route."""
        cfg = self.config
        if not self.dragging:
            self.mouse.begin_drag(self.client_id)
            self.dragging = True
            self.drag_t = 0.0
        g = np.asarray(obs.gripper_xz, float)
        s, _ = route.project(g[None])
        s = float(s[0])
        speed = route.speed_at(s)
        if self.mode != "demonstrate" and speed == cfg.speed:
            speed = cfg.correction_speed
        # Lead by speed / gain: the inbox's proportional law then moves the gripper at
        # that speed, and pulls it back onto the route when it is off.
        cursor = route.point(s + speed / cfg.gain)
        if obs.held:
            cursor = self._aim_tip(obs, route, s, cursor)
        self._wobble = _ar1(self.rng, self._wobble, cfg.wobble, self._rho)
        self.mouse.set_target(cursor + self._wobble, client_id=self.client_id)
        self.drag_t += self.dt

    def _aim_tip(self, obs: Observation, route: Route, s: float, cursor: np.ndarray) -> np.ndarray:
        """Near the board a person aims the peg, not the gripper: the cursor's height follows
        the peg's tip as it hangs in the hand now; a tip stuck on the board's face off the
        opening is pulled back to the stand-off first."""
        geo = self.geometry
        g = np.asarray(obs.gripper_xz, float)
        tip_x, tip_z = float(obs.peg_tip[0]), float(obs.peg_tip[2])
        standoff = route.points[-2]
        if s < route.cum[-3] - 1e-9:  # the level run has not begun
            return cursor
        depth = geo.depth(tip_x)
        if depth < -0.01:  # frozen once the tip is about to enter: pushing on, the peg may tilt
            self._aim_dz = self._sag0 - (tip_z - g[1])
        cursor = cursor + [0.0, self._aim_dz]
        off = abs(tip_z - geo.slot_z[self.slot]) > self._aim
        if self._retract or (-0.008 <= depth <= 0.004 and off):
            self._retract = g[0] > standoff[0] + 0.005
            return np.array([standoff[0] - 0.01, cursor[1]])
        return cursor

    def _release(self, obs: Observation) -> None:
        self.mouse.end_drag(self.client_id)
        self.dragging = False
        if self.corrections and self.corrections[-1].end_t is None:
            c = self.corrections[-1]
            c.end_t = self.t
            c.heading_after = self.heading(obs)

    def _grip_keys(self, obs: Observation) -> None:
        """Close while arriving at the peg, open once the peg is deep in its slot."""
        cfg = self.config
        if not obs.held and self._approach is not None and self.pressed != "close":
            peg = self._approach.end
            g = obs.gripper_xz
            if abs(g[0] - peg[0]) < 0.005 and g[1] - peg[1] < cfg.close_above:
                if self.dragging:
                    self.mouse.close_grip()  # as a person closes the hand while arriving
                    self.pressed = "close"
                elif obs.grip < 0.5:
                    self.grip_wait += self.dt
                    if self.grip_wait >= self.react + cfg.patience:  # the actor does not close: press G
                        self.mouse.close_grip()
                        self.pressed = "close"
                        self.grip_wait = 0.0
        if obs.held and self._deep(obs) and self.pressed != "open":
            if self.dragging:
                self.mouse.open_grip()
                self.pressed = "open"
            else:
                self.grip_wait += self.dt
                if self.grip_wait >= self.react + cfg.patience:  # the actor does not let go: press H
                    self.mouse.open_grip()
                    self.pressed = "open"
                    self.grip_wait = 0.0

    def tick(self, obs: Observation) -> None:
        """One control step: look at the scene and the bars, then move the mouse (or not)."""
        self._track.append(np.asarray(obs.gripper_xz, float).copy())
        self.t += self.dt
        if self.mode == "scenario" and self.scenario_done:
            return  # left alone to finish
        routes = self._routes(obs)
        if routes is not None:
            drag, judge = routes
            if self.mode == "demonstrate":
                self._drag(obs, drag)
            elif self.dragging:
                self._drag(obs, judge)  # a correction aims at the route itself, not this trial's variant
                if self.drag_t >= self.config.min_drag and self._back_on_route(obs, judge):
                    self._release(obs)
                    if self.mode == "scenario" and obs.held:
                        self.scenario_done = True
                        return
            else:
                problem = self.trouble(obs, judge)
                self.worry = self.worry + self.dt if problem is not None else 0.0
                if problem is not None and self.worry >= self.react:
                    self.worry = 0.0
                    self.react = self.reaction_delay()
                    self.corrections.append(Correction(self.t, bool(obs.held), problem, self.heading(obs)))
                    self._drag(obs, judge)
                    if obs.held and obs.grip < 0.5:
                        self.mouse.close_grip()  # the fingers are opening: taking over, hold on to the peg
        self._grip_keys(obs)

