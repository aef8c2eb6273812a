"""``teleop figure4``: Figure 4 of the paper reproduced headless, a scripted hand on the browser's mouse inbox.

- :mod:`teleop.figure4.hand`: the scripted hand (routes, human noise, when it steps in);
- :mod:`teleop.figure4.reproduction`: the browser's session, training and scenario trials, results;
- :mod:`teleop.figure4.draw`: the three-panel picture.
"""

from teleop.figure4.draw import bar_segments, draw_figure
from teleop.figure4.hand import MODES, HandConfig, Route, ScriptedHand, carry_route
from teleop.figure4.reproduction import (
    AIMS, INTERPRETATIONS, Exemplar, Figure4Config, Figure4Result, Frame, Reproduction, ScenarioTrial,
    TrainingTrial, aims, main, payload,
)

__all__ = [
    "AIMS", "INTERPRETATIONS", "MODES", "Exemplar", "Figure4Config", "Figure4Result", "Frame", "HandConfig",
    "Reproduction", "Route", "ScenarioTrial", "ScriptedHand", "TrainingTrial", "aims", "bar_segments",
    "carry_route", "draw_figure", "main", "payload",
]
