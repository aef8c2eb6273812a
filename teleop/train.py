"""``teleop train``: learn from recordings.

"As recorded": the recorded transitions (s, aS, aE, k, r, s') are fed to a fresh
learner, but its actor's own ``aA = πA(s)`` is recomputed, so the supervisory
error of Eq. 1 is ``aS − aA_fresh`` (the recorded aA belongs to another actor
and would teach the fresh one the old actor's mistakes), and the TD error is the
fresh critic's δ on the recorded reward and states (the recorded δ came from the
old critic). The recorded aE and k are used as they were, so the exploration
term ``k δ aE`` credits the exploration that actually happened.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from teleop.errors import ConfigError, RecordingError
from teleop.replay import (RecordedSession, load,
                           sim_config_of, transitions)

if TYPE_CHECKING:
    from teleop.learner import SupervisedActorCritic

_log = logging.getLogger(__name__)

__all__ = ["TrainResult", "train"]


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` did."""

    recordings: int
    """Files used."""
    transitions: int
    """Learner updates made (over all epochs)."""
    trials: int
    """Recorded trials passed through (per epoch)."""
    supervised_share: float
    """Share of the transitions with a supervisor action and k < 1."""
    epochs: int
    """Passes over the recordings."""
    cut_off: tuple[str, ...] = ()
    """Files that were cut off (a crash): used up to their last flush."""


def _learner_for(rs: RecordedSession, seed: int | None) -> SupervisedActorCritic:
    from teleop.tasks.peg import make_learner, recorded_configs

    name = str(rs.recording.path)
    try:
        session, setup = recorded_configs(rs.metadata["parameters"])
    except (KeyError, TypeError, ConfigError) as exc:
        raise RecordingError(f"{name!r} has unusable session parameters: {exc}") from None
    seed = session.get("seed", 0) if seed is None else seed
    return make_learner(setup, sim_config_of(rs), np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2]))


def train(paths: Sequence[str | Path], save: str | Path, *, model_path: str | Path | None = None,
          epochs: int = 1, seed: int | None = None) -> TrainResult:
    """Pass recorded sessions through a fresh learner and save it.

    For every recorded step, in order, with ``begin_trial`` at every trial start:
    ``aA = πA(s)`` of the fresh actor, then ``update(s, aA, aE, aS, k, r, s',
    terminal)`` with the recorded aE, aS, k, r and states (see the module
    docstring for why aA is recomputed). Steps of a trial cut off before its end
    are used up to the last complete transition.

    Args:
        paths: Recordings (same model and learner parameters: the first one's are used),
            or one recording.
        save: The ``.npz`` to write the learner to.
        model_path: The scene they were recorded with; None for the built-in one.
        epochs: Passes over all recordings.
        seed: Seed of the fresh learner's generator; None takes the first recording's.

    Raises:
        RecordingError: A file is unusable or from another model.
        ConfigError: No files, or ``epochs`` < 1.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]  # one recording (a string is not a list of its characters)
    if not paths:
        raise ConfigError("teleop train needs at least one recording")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ConfigError(f"epochs must be an integer >= 1, got {epochs!r}")
    sessions = [load(p, model_path) for p in paths]
    learner = _learner_for(sessions[0], seed)
    n = supervised = trials = 0
    for _ in range(epochs):
        trials = 0
        for rs in sessions:
            for st, s_next, terminal, first in transitions(rs):
                if first:
                    learner.begin_trial()
                    trials += 1
                a_actor = learner.act(st.s)
                learner.update(st.s, a_actor, st.a_explore, st.a_super, st.k, st.r, s_next, terminal)
                n += 1
                supervised += st.a_super is not None and st.k < 1.0
    if n == 0:
        raise RecordingError(f"{', '.join(repr(str(p)) for p in paths)}: no complete control step to learn "
                             "from (cut off before the first flush?); no learner written")
    learner.save(save)
    return TrainResult(recordings=len(sessions), transitions=n, trials=trials,
                       supervised_share=supervised / n, epochs=epochs,
                       cut_off=tuple(str(rs.recording.path) for rs in sessions if rs.recording.truncated))
