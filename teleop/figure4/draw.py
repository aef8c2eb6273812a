"""The picture of ``teleop figure4``: three side views of one scenario trial, bars and paths drawn on them."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from teleop.tasks.peg import PegGeometry

if TYPE_CHECKING:
    from teleop.figure4.reproduction import Exemplar, Frame
    from teleop.offscreen import SideView

__all__ = ["bar_segments", "draw_figure", "placeholder"]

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


def placeholder(view: SideView, qpos: np.ndarray, path: Path) -> None:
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

