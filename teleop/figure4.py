"""Figure 4 reproduced: a scripted hand supervises through the browser's mouse inbox.

The paper's Figure 4 (section 3.2): "(a) the actor heads for the wrong slot ...
(b) a momentary correction by the human supervisor places the robot on track
for the upper target, after which (c) the actor completes the sub-task
autonomously." Here a :class:`ScriptedHand` plays the person. It drives the
session the browser builds (a drag takes over, k = 0; released, the actor drives
alone, k = 1) only through the :class:`teleop.supervisors.MouseSupervisor`'s
public methods, at the browser's rate, on a simulated clock. It knows the
hidden target slot, as the person does; the actor does not.

Training: trials on a seeded shuffle of the three slots. The hand demonstrates
the first ones and afterwards lets go, stepping in only when the bars (the
actor's predicted path) leave the route it would take, or the actor stalls.
Scenario: the actor alone heads for a wrong slot; the hand gives one brief
correction onto the target's route, lets go, and the actor is left to finish.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from teleop.errors import ConfigError, check_count, check_number
from teleop.supervisors import MouseSupervisor
from teleop.tasks.peg import SLOTS, Observation, PegGeometry

if TYPE_CHECKING:
    import argparse

    from teleop.offscreen import SideView
    from teleop.session import StepRecord, TrialResult

__all__ = [
    "AIMS",
    "Exemplar",
    "Figure4Config",
    "Figure4Result",
    "Frame",
    "HandConfig",
    "INTERPRETATIONS",
    "MODES",
    "Reproduction",
    "Route",
    "ScenarioTrial",
    "ScriptedHand",
    "TrainingTrial",
    "aims",
    "bar_segments",
    "carry_route",
    "cli_main",
    "draw_figure",
    "payload",
]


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


# -- the reproduction ------------------------------------------------------------------

@dataclass(frozen=True)
class Figure4Config:
    """One reproduction of Figure 4: how many trials of each kind, and the hand."""

    seed: int = 0
    """Master seed: the session's, the slot order's and the hand's generators derive from it."""
    training_trials: int = 21
    """Training trials, on a seeded shuffle of the three slots (seven rounds of three)."""
    demo_trials: int = 12
    """Of those, the first ones the hand demonstrates whole (four rounds: four per slot)."""
    scenario_trials: int = 10
    """Scenario trials after training: the actor alone, one brief correction."""
    hand: HandConfig = field(default_factory=HandConfig)
    """How the hand moves."""
    heading_s: float = 3.0
    """Horizon of the prediction the hand reads a heading from [s] (the bars show its first second)."""

    def __post_init__(self) -> None:
        check_count("seed", self.seed, 0)
        check_count("training_trials", self.training_trials, 0)
        check_count("demo_trials", self.demo_trials, 0)
        check_count("scenario_trials", self.scenario_trials, 0)
        if self.demo_trials > self.training_trials:
            raise ConfigError(f"demo_trials ({self.demo_trials}) cannot exceed training_trials "
                              f"({self.training_trials})")
        if self.training_trials + self.scenario_trials == 0:
            raise ConfigError("figure4 needs at least one trial")
        check_number("heading_s", self.heading_s, positive=True)


@dataclass(frozen=True)
class TrainingTrial:
    """One training trial (a row of results.json's ``training``)."""

    trial: int
    """Trial number in the session, from 1."""
    slot: str
    """The hidden target slot."""
    mode: str
    """demonstrate or supervise."""
    outcome: str
    """The session's outcome."""
    time_s: float
    """Trial length [s]."""
    person_share: float
    """Share of the trial's steps the person drove (the mouse supervisor active)."""
    corrections: int
    """Drags the hand started in a trial the actor was driving."""


@dataclass(frozen=True)
class ScenarioTrial:
    """One scenario trial (a row of results.json's ``scenario.trials``)."""

    trial: int
    """Trial number in the session, from 1."""
    slot: str
    """The hidden target slot."""
    predicted_slot_from_grasp: str | None
    """When this target was picked: where the actor's prediction from the grasp on the stand
    headed (the target is neither that slot nor the last trial's)."""
    predicted_slot_before: str | None
    """Where the actor's prediction headed when the hand stepped in (held peg)."""
    predicted_slot_after: str | None
    """Where it headed right after the hand let go."""
    correction_s: float | None
    """Length of the one correction, from press to release (or to the trial's end) [s];
    None: no correction."""
    released: bool
    """The hand let go before the trial ended (else the trial cannot count as the actor's)."""
    correction_reason: str | None
    """What the hand saw when it stepped in."""
    help_before_s: float
    """Time the hand drove before the peg was held (approach and grasp) [s]."""
    outcome: str
    """The session's outcome; after the correction nobody touched the mouse."""
    time_s: float
    """Trial length [s]."""
    person_share: float
    """Share of the trial's steps the person drove."""


@dataclass(frozen=True)
class Frame:
    """A moment of a scenario trial, for the figure."""

    step: int
    """Control steps of the trial before this moment."""
    qpos: np.ndarray
    """The simulation's positions then (nq,)."""
    bars: np.ndarray
    """The bars: the actor's predicted gripper positions over 1 s, (H, 2) [m]."""
    ahead: np.ndarray
    """The longer prediction the heading is read from, (H', 2) [m]."""
    heading: str | None
    """The slot it heads for."""


@dataclass(frozen=True)
class Exemplar:
    """The scenario trial drawn in fig4.png: (a) heading wrong, (b) the correction, (c) the end."""

    trial: int
    """Trial number in the session."""
    slot: str
    """The target slot."""
    before: Frame
    """When the hand stepped in."""
    release: Frame
    """When the hand let go."""
    end: Frame
    """The last step before the trial ended."""
    path: np.ndarray
    """Gripper positions of the whole trial, (n, 2) [m]."""
    person: np.ndarray
    """Whether the person drove each of those steps, (n,)."""
    control_dt: float
    """The control period [s]: a frame's time is its step times this."""
    outcome: str
    """How the trial ended."""


@dataclass(frozen=True)
class Figure4Result:
    """Everything one reproduction produced."""

    config: Figure4Config
    training: list[TrainingTrial]
    scenario: list[ScenarioTrial]
    exemplar: Exemplar | None
    parameters: dict[str, Any]
    """The session's, the mouse's and the reproduction's parameters."""

    def summary(self) -> dict[str, Any]:
        """The aggregates of issue 12's aims, plus counts, for results.json."""
        return summarise(self.training, self.scenario)


def summarise(training: list[TrainingTrial], scenario: list[ScenarioTrial]) -> dict[str, Any]:
    """Training success and late person share; the scenario's aggregates."""
    out: dict[str, Any] = {}
    if training:
        last = training[-5:]
        out["training_success"] = sum(t.outcome == "success" for t in training) / len(training)
        out["person_share_last5"] = float(np.mean([t.person_share for t in last]))
    corrected = [s for s in scenario if s.correction_s is not None]
    wrong = [s for s in scenario if s.predicted_slot_before not in (None, s.slot)]
    switched = [s for s in wrong if s.predicted_slot_after == s.slot]
    out["scenario_trials"] = len(scenario)
    out["corrected"] = len(corrected)
    out["success_after_correction"] = (sum(s.outcome == "success" and s.released for s in corrected)
                                       / len(corrected) if corrected else None)
    out["success"] = sum(s.outcome == "success" for s in scenario) / len(scenario) if scenario else None
    out["median_correction_s"] = float(np.median([s.correction_s for s in corrected])) if corrected else None
    out["wrong_slot_predicted_before"] = len(wrong) / len(scenario) if scenario else None
    out["switched_to_target"] = len(switched) / len(wrong) if wrong else None
    return out


AIMS = (
    ("success_after_correction", ">=", 0.9),
    ("median_correction_s", "<=", 1.5),
    ("switched_to_target", ">=", 0.9),
    ("person_share_last5", "<=", 0.3),
    ("training_success", ">=", 0.9),
)
"""Issue 12's aims for figure4: (aggregate, comparison, threshold)."""


def aims(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each aim's value, threshold and whether it is met."""
    out = {}
    for name, op, bound in AIMS:
        v = summary.get(name)
        met = v is not None and (v >= bound if op == ">=" else v <= bound)
        out[name] = {"value": v, "aim": f"{op} {bound:g}", "met": bool(met)}
    return out


class Reproduction:
    """The browser's session, its mouse inbox on a simulated clock, and the scripted hand.

    The session is configured exactly as ``teleop serve`` configures it for a
    person (a drag takes over, k = 0; released, the actor drives, k = 1; a
    trial waits for its start); the hand writes only the mouse inbox. The
    runner plays the page: it sets each next trial's target slot, and presses
    Start for trials the actor begins.

    Args:
        config: Trials and the hand.
        progress: Show a progress bar over trials (stderr).
    """

    def __init__(self, config: Figure4Config = Figure4Config(), *, progress: bool = False) -> None:
        from teleop.session import Session, SessionConfig

        self.config = config
        self.progress = progress
        order_seq, hand_seq = np.random.SeedSequence(config.seed, spawn_key=(7,)).spawn(2)
        self._order_rng = np.random.default_rng(order_seq)
        self.training_slots = self._shuffle(config.training_trials)
        # Scenario targets are picked when the previous trial is past the fork; one uniform
        # number per trial makes the pick a function of what the actor heads for then.
        self._scenario_u = self._order_rng.random(config.scenario_trials)
        first = self.training_slots[0] if self.training_slots else "upper"
        # The browser's session (web.app.make_session) under the person's authority rule.
        self.session_config = SessionConfig(slot=first, k="auto", supervisor_min_weight=1.0,
                                            wait_for_start=True, seed=config.seed)
        self.session = Session(self.session_config)
        self.clock = [0.0]
        sim = self.session.sim.config
        self.mouse = MouseSupervisor(max_speed=sim.max_speed, workspace=sim.workspace,
                                     clock=lambda: self.clock[0])
        self.session.set_supervisor(self.mouse)
        self.dt = sim.control_dt
        self.hand = ScriptedHand(self.mouse, self.session.task.geometry, self.session.predict_from,
                                 config.hand, np.random.default_rng(hand_seq), control_dt=self.dt,
                                 heading_s=config.heading_s)
        self._next_scenario: tuple[str, str | None] | None = None
        self.on_step: Callable[[Observation, StepRecord], None] | None = None
        """Called after every control step with the observation before it and its StepRecord."""

    def _shuffle(self, n: int) -> list[str]:
        """``n`` target slots: rounds of the three slots, each round in a seeded order."""
        slots: list[str] = []
        while len(slots) < n:
            slots.extend(str(s) for s in self._order_rng.permutation(SLOTS))
        return slots[:n]

    def _scenario_pick(self, u: float) -> tuple[str, str | None]:
        """A scenario target the actor is unlikely to head for, and where it does head.

        The actor heads where the last correction took it more often than not, or
        where its prediction from the grasp on the stand leads (the bars a person
        sees there, carried on): the target is one of the slots that is neither,
        chosen with ``u``.
        """
        geo = self.session.task.geometry
        grasp = np.array([geo.rest[0], geo.rest[2], 1.0])
        heads = self.hand.predicted_slot(grasp, np.array([geo.peg_half_length, 0.0]),
                                         horizon_s=self.config.heading_s + 2.0)
        last = self.session.task.slot
        choices = [s for s in SLOTS if s not in (last, heads)]
        return choices[min(int(u * len(choices)), len(choices) - 1)], heads

    def run(self) -> Figure4Result:
        """Training, then the scenario trials; returns everything measured."""
        from tqdm import tqdm

        cfg = self.config
        plan = [(slot, "demonstrate" if i < cfg.demo_trials else "supervise")
                for i, slot in enumerate(self.training_slots)]
        plan += [(None, "scenario")] * cfg.scenario_trials
        training: list[TrainingTrial] = []
        scenario: list[ScenarioTrial] = []
        exemplars: list[tuple[ScenarioTrial, Exemplar]] = []
        with tqdm(total=len(plan), unit="trial", desc="figure4", disable=not self.progress, leave=False,
                  dynamic_ncols=True) as bar:
            for i, (slot, mode) in enumerate(plan):
                from_grasp = None
                if slot is None:  # a scenario trial: the target was picked during the last trial
                    slot, from_grasp = self._next_scenario
                nxt = plan[i + 1][0] if i + 1 < len(plan) else None
                u = self._scenario_u[i + 1 - cfg.training_trials] if nxt is None and i + 1 < len(plan) else None
                result, exemplar = self._trial(slot, mode, nxt, u)
                if mode == "scenario":
                    row = self._scenario_row(result, slot, from_grasp)
                    scenario.append(row)
                    if exemplar is not None:
                        exemplars.append((row, exemplar))
                else:
                    training.append(TrainingTrial(result.trial, slot, mode, result.outcome, result.time_s,
                                                  result.supervisor_active_share, len(self.hand.corrections)))
                bar.set_postfix_str(f"{mode} {slot} {result.outcome}", refresh=False)
                bar.update(1)
        return Figure4Result(cfg, training, scenario, _choose_exemplar(exemplars), self.parameters())

    def _scenario_row(self, result: TrialResult, slot: str, from_grasp: str | None) -> ScenarioTrial:
        hand = self.hand
        held = [c for c in hand.corrections if c.held]
        c = held[0] if held else None
        before = sum((x.end_t if x.end_t is not None else hand.t) - x.start_t for x in hand.corrections if not x.held)
        return ScenarioTrial(
            trial=result.trial, slot=slot, predicted_slot_from_grasp=from_grasp,
            predicted_slot_before=None if c is None else c.heading_before,
            predicted_slot_after=None if c is None else c.heading_after,
            correction_s=None if c is None else round((hand.t if c.end_t is None else c.end_t) - c.start_t, 9),
            released=c is not None and c.end_t is not None,
            correction_reason=None if c is None else c.reason,
            help_before_s=round(before, 9), outcome=result.outcome, time_s=result.time_s,
            person_share=result.supervisor_active_share,
        )

    def _trial(self, slot: str, mode: str, next_slot: str | None,
               u: float | None) -> tuple[TrialResult, Exemplar | None]:
        """Run one trial with the hand in ``mode``.

        Args:
            slot: This trial's target (the session already has it).
            mode: What the hand does.
            next_slot: The next trial's target, or None: a scenario target, picked with
                ``u`` whenever the hand is not dragging (the session starts the next
                trial the moment this one ends, with the slot set last).
            u: A uniform number for that pick.

        Returns:
            The session's trial result and, for a scenario trial with a correction of
            the held peg, the frames the figure needs (else None).
        """
        session, hand = self.session, self.hand
        obs = session.task.observe()
        if obs.slot != slot:
            raise RuntimeError(f"trial aimed at {slot!r} but the session has {obs.slot!r}")
        if next_slot is not None:
            session.set_slot(next_slot)
        hand.begin_trial(slot, mode, obs)
        if mode != "demonstrate":
            self.clock[0] += hand.reaction_delay()  # the person looks at the bars, then presses Start
            session.start_trial()
        capture = mode == "scenario"
        frames: dict[str, Frame] = {}
        path: list[np.ndarray] = []
        person: list[bool] = []
        last_obs, last_qpos = obs, session.sim.data.qpos.copy()
        n = len(session.results)
        while len(session.results) == n:
            obs = session.task.observe()
            first = next((c for c in hand.corrections if c.held), None)
            open_before = first is not None and first.end_t is None
            hand.tick(obs)
            if next_slot is None and u is not None and not hand.dragging:
                self._next_scenario = self._scenario_pick(u)
                session.set_slot(self._next_scenario[0])
            if capture:
                first = next((c for c in hand.corrections if c.held), None)
                if first is not None and "before" not in frames:
                    frames["before"] = self._frame(obs, len(path))
                if first is not None and open_before and first.end_t is not None:
                    frames["release"] = self._frame(obs, len(path))
                last_obs, last_qpos = obs, session.sim.data.qpos.copy()
            rec = session.step()
            self.clock[0] += self.dt
            if rec is not None and self.on_step is not None:
                self.on_step(obs, rec)
            if rec is not None and capture:
                path.append(np.asarray(obs.gripper_xz, float).copy())
                person.append(bool(rec.supervisor_active))
        hand.end_trial()
        result = session.results[-1]
        exemplar = None
        if capture and "before" in frames and "release" in frames:
            end = self._frame(last_obs, len(path) - 1, qpos=last_qpos)
            exemplar = Exemplar(result.trial, slot, frames["before"], frames["release"], end,
                                np.array(path), np.array(person), self.dt, result.outcome)
        return result, exemplar

    def _frame(self, obs: Observation, step: int, qpos: np.ndarray | None = None) -> Frame:
        s = obs.s
        ahead = self.session.predict_from(s, max(1, round(self.config.heading_s / self.dt)))
        return Frame(step=step, qpos=self.session.sim.data.qpos.copy() if qpos is None else qpos,
                     bars=self.session.predict_from(s), ahead=ahead, heading=self.hand.heading(obs))

    def parameters(self) -> dict[str, Any]:
        """Every parameter: the session's (as the browser's), the mouse's, the hand's, the trials'."""
        from dataclasses import asdict

        import inspect

        cfg = self.config
        sim = self.session.sim.config
        # The browser's inbox: its defaults, with the controller's speed limit and workspace.
        mouse = {name: p.default for name, p in inspect.signature(MouseSupervisor).parameters.items()
                 if p.default is not inspect.Parameter.empty and name != "clock"}
        mouse.update(max_speed=sim.max_speed, workspace=list(sim.workspace), clock="simulated: control steps")
        return {
            "figure4": {k: v for k, v in asdict(cfg).items() if k != "hand"},
            "hand": asdict(cfg.hand),
            "mouse": mouse,
            **self.session.parameters(),
        }


def _choose_exemplar(exemplars: list[tuple[ScenarioTrial, Exemplar]]) -> Exemplar | None:
    """The trial to draw: the paper's case (middle, then upper) if there is one, else any
    successful trial whose predicted slot switched from a wrong one to the target."""
    good = [(row, e) for row, e in exemplars if row.outcome == "success"
            and row.predicted_slot_before not in (None, row.slot) and row.predicted_slot_after == row.slot]
    for want in (("upper", "middle"), ("upper", None), (None, None)):
        for row, e in good:
            if want[0] in (None, row.slot) and want[1] in (None, row.predicted_slot_before):
                return e
    return exemplars[0][1] if exemplars else None


# -- the figure ------------------------------------------------------------------------

_BAR = "#ffd21f"  # the bars, as the browser draws them
_PERSON = "#ff7a1a"  # where the person dragged
_ACTOR = "#39b3ff"  # where the actor drove alone


def bar_segments(start: np.ndarray, path: np.ndarray, *, spacing: float = 0.012,
                 half: float = 0.01) -> np.ndarray:
    """Short bars across a predicted path, one every ``spacing`` of arc length (Figure 4).

    Args:
        start: Where the gripper is now, (2,) [m].
        path: Predicted gripper positions, (H, 2) [m].
        spacing: Arc length between bars [m]: distinct bars however slow the actor is.
        half: Half the length of a bar [m].

    Returns:
        Bar end points, (n, 2, 2) [m]; empty if the path does not move.
    """
    pts = np.vstack([np.asarray(start, float).reshape(1, 2), np.asarray(path, float).reshape(-1, 2)])
    seg = np.diff(pts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate(([0.0], np.cumsum(length)))
    if cum[-1] < spacing:
        return np.zeros((0, 2, 2))
    out = []
    for s in np.arange(spacing, cum[-1] + 1e-9, spacing):
        i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
        while length[i] == 0 and i > 0:
            i -= 1
        t = seg[i] / max(length[i], 1e-12)
        p = pts[i] + (s - cum[i]) * t
        n = np.array([-t[1], t[0]]) * half
        out.append([p - n, p + n])
    return np.array(out)


def draw_figure(exemplar: Exemplar, path: Path, *, geometry: PegGeometry, caption: str = "",
                view: SideView | None = None) -> None:
    """fig4.png: (a) the actor heading for a wrong slot, (b) the brief correction, (c) the actor finishing.

    Each panel is an offscreen render of the same scene (:class:`teleop.offscreen.SideView`)
    with the bars, the predicted end, the target slot's arrow and the gripper's path drawn on top.

    Raises:
        teleop.offscreen.RenderError: No offscreen rendering here.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from teleop.offscreen import SideView

    view = view or SideView()
    e = exemplar
    control_dt = e.control_dt
    corr = e.release.step - e.before.step
    panels = [
        (e.before, f"(a) {e.before.step * control_dt:.1f} s: the actor heads for the {e.before.heading or '?'} slot"),
        (e.release, f"(b) {e.release.step * control_dt:.1f} s: after a {corr * control_dt:.2f} s correction"),
        (e.end, f"(c) {(e.end.step + 1) * control_dt:.1f} s: "
                + ("the actor completes the insertion alone" if e.outcome == "success"
                   else f"the actor alone: {e.outcome.replace('_', ' ')}")),
    ]
    w, h = view.config.width, view.config.height
    fig, axes = plt.subplots(1, 3, figsize=(3 * w / 100, h / 100 + 0.75), dpi=100)
    for ax, (frame, title) in zip(axes, panels):
        ax.imshow(view.render(frame.qpos))
        ax.set_title(title, fontsize=10)
        ax.set_axis_off()
        _draw_overlay(ax, view, e, frame, geometry)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower left", ncol=len(labels), fontsize=8, frameon=False,
               bbox_to_anchor=(0.005, 0.0))
    if caption:
        fig.text(0.995, 0.012, caption, ha="right", va="bottom", fontsize=8)
    fig.subplots_adjust(left=0.005, right=0.995, top=0.93, bottom=0.07, wspace=0.02)
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


def _draw_overlay(ax: Any, view: SideView, e: Exemplar, frame: Frame, geometry: PegGeometry) -> None:
    """Paths so far, the bars and predicted end at this moment, and the target's arrow."""
    person = e.person[: frame.step]
    path = e.path[: frame.step + 1]
    # The gripper's path up to now, coloured by who drove each step.
    for i in range(len(path) - 1):
        colour = _PERSON if person[i] else _ACTOR
        uv = view.project(path[i:i + 2])
        ax.plot(uv[:, 0], uv[:, 1], color=colour, lw=2.2 if person[i] else 1.6, solid_capstyle="round")
    ax.plot([], [], color=_ACTOR, lw=1.6, label="actor drove")
    ax.plot([], [], color=_PERSON, lw=2.2, label="person dragged")
    start = e.path[frame.step] if frame.step < len(e.path) else e.path[-1]
    if frame is not e.end:
        bars = bar_segments(start, frame.bars)
        for b in bars:
            uv = view.project(b)
            ax.plot(uv[:, 0], uv[:, 1], color=_BAR, lw=1.8, solid_capstyle="butt")
        ax.plot([], [], color=_BAR, lw=1.8, label="bars: where the actor would go in the next 1 s")
        more = view.project(np.vstack([frame.bars[-1:], frame.ahead]))
        ax.plot(more[:, 0], more[:, 1], color=_BAR, lw=1.0, ls=":", label="its prediction carried on to 3 s")
        end = view.project(frame.ahead[-1:])[0]
        ax.plot(*end, "o", ms=7, mfc="none", mec=_BAR, mew=2.0, label="predicted end")
    z = geometry.slot_z[e.slot]
    tail, head = view.project(np.array([[geometry.wall_x + 0.15, z], [geometry.wall_x + 0.055, z]]))
    ax.annotate("", xy=head, xytext=tail, arrowprops=dict(arrowstyle="-|>", color="#ff3030", lw=2.5))
    ax.text(tail[0] - 4, tail[1] - 6, "target", color="#ff3030", fontsize=8, ha="right", va="bottom")


def _placeholder(view: SideView, qpos: np.ndarray, path: Path) -> None:
    """fig4.png when no scenario trial had a correction: the scene, and a note saying so."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = view.config.width, view.config.height
    fig, axes = plt.subplots(1, 3, figsize=(3 * w / 100, h / 100 + 0.75), dpi=100)
    img = view.render(qpos)
    for ax, title in zip(axes, ("(a)", "(b)", "(c)")):
        ax.imshow(img)
        ax.set_title(f"{title} no scenario trial had a correction", fontsize=10)
        ax.set_axis_off()
    fig.subplots_adjust(left=0.005, right=0.995, top=0.93, bottom=0.07, wspace=0.02)
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


INTERPRETATIONS = (
    "'Momentary correction' (Figure 4(b)) is one drag of the mouse: from the press after the person's "
    "reaction delay (0.25-0.45 s after the bars went wrong) to the release; correction_s is its length.",
    "'Heads for the wrong slot' (Figure 4(a)) is read off the actor's kinematic prediction over 3 s from the "
    "state when the hand steps in: the slot where it reaches the board, else the slot whose route it runs "
    "nearest to; the bars drawn are its first second, as the browser draws them.",
    "'Completes the sub-task autonomously' (Figure 4(c)): after the release nobody touches the mouse again in "
    "that trial; only the session's outcome 'success' (peg inserted and let go) counts.",
    "'After 20 learning trials' (Figure 4's caption): 21 training trials, seven rounds of the three slots in a "
    "seeded order; the hand demonstrates the first twelve and supervises the rest.",
    "The target slot is hidden from the actor (section 3.2): the actor's state is (x, z, held); the hand and "
    "the results know the slot.",
    "Scenario targets are chosen where the actor is likely to go wrong: neither the last trial's slot nor the "
    "slot its prediction from the grasp leads to; wrong_slot_predicted_before reports how often it did.",
)
"""Every reading of an ambiguous sentence of the paper this reproduction needed."""


def payload(result: Figure4Result) -> dict[str, Any]:
    """results.json: parameters, interpretations, every trial, the aggregates and the aims."""
    from dataclasses import asdict

    import mujoco

    import teleop

    summary = result.summary()
    scenario = {k: summary[k] for k in ("success_after_correction", "median_correction_s",
                                        "wrong_slot_predicted_before", "switched_to_target", "success",
                                        "corrected", "scenario_trials")}
    e = result.exemplar
    return {
        "command": "figure4",
        "seed": result.config.seed,
        "learner_changes": "none: the session's defaults, as teleop serve uses them",
        "parameters": result.parameters,
        "interpretations": list(INTERPRETATIONS),
        "training": [asdict(t) for t in result.training],
        "scenario": {"trials": [asdict(s) for s in result.scenario], **scenario},
        "summary": summary,
        "aims": aims(summary),
        "figure": None if e is None else {
            "file": "fig4.png", "trial": e.trial, "slot": e.slot,
            "panels_s": [round(e.before.step * e.control_dt, 3), round(e.release.step * e.control_dt, 3),
                         round((e.end.step + 1) * e.control_dt, 3)],
            "heading": [e.before.heading, e.release.heading],
        },
        "versions": {"teleop": teleop.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__},
    }


def summary_line(result: Figure4Result, out: Path) -> str:
    """The one line ``teleop figure4`` ends with: the aims' numbers and where the files are."""
    s = result.summary()
    met = aims(s)
    corrected = [x for x in result.scenario if x.correction_s is not None]
    ok = sum(x.outcome == "success" and x.released for x in corrected)
    none = len(result.scenario) - len(corrected)

    def num(v: float | None, unit: str = "") -> str:
        return "n/a" if v is None else f"{v:.2f}{unit}"

    train_ok = sum(t.outcome == "success" for t in result.training)
    return (
        f"teleop figure4: seed {result.config.seed}: training {train_ok}/{len(result.training)} succeeded, "
        f"person's share over the last 5 {num(s.get('person_share_last5'))}; scenario: {ok}/{len(corrected)} "
        f"succeeded after one correction (median {num(s['median_correction_s'], ' s')}"
        f"{f', {none} needed none' if none else ''}), wrong slot predicted before in "
        f"{num(s['wrong_slot_predicted_before'])}, then switched to the target in {num(s['switched_to_target'])}; "
        f"aims met {sum(a['met'] for a in met.values())}/{len(met)} -> {out / 'results.json'}, {out / 'fig4.png'}"
    )


def cli_main(args: argparse.Namespace) -> int:
    """``teleop figure4``: parse-level values in, results.json and fig4.png out."""
    from teleop.headless import write_json
    from teleop.offscreen import SideView
    from teleop.paths import write_together

    config = Figure4Config(seed=args.seed, training_trials=args.training_trials, demo_trials=args.demo_trials,
                           scenario_trials=args.scenario_trials)
    view = SideView()  # before any work: no offscreen rendering is one line now, not after the run
    try:
        rep = Reproduction(config, progress=True)
        result = rep.run()
        data = payload(result)
        geometry, qpos = rep.session.task.geometry, rep.session.sim.data.qpos.copy()

        def figure(path: Path) -> None:
            if result.exemplar is None:
                _placeholder(view, qpos, path)
            else:
                draw_figure(result.exemplar, path, geometry=geometry,
                            caption=f"teleop figure4 --seed {config.seed}: scenario trial {result.exemplar.trial}, "
                                    f"target {result.exemplar.slot}", view=view)

        write_together(args.out, {"results.json": lambda p: write_json(p, data), "fig4.png": figure})
    finally:
        view.close()
    print(summary_line(result, args.out))
    return 0
