"""Gymnasium environments on the project's tasks: ``teleop/PegInsertion-v0``, ``teleop/ShipSteering-v0``.

Both are thin adapters over the task protocol (:class:`teleop.tasks.base.Task`):
the rules (reward, outcomes, what is terminal) stay in :mod:`teleop.tasks.peg`
and :mod:`teleop.tasks.ship`. Installing the ``gym`` extra registers them, so
``gymnasium.make("teleop/PegInsertion-v0")`` needs no import of this package
(see :func:`register_envs` and :mod:`teleop.envs.hook`). Importing this module
does not import gymnasium; the environment modules do, and say how to install it.
"""

from __future__ import annotations

__all__ = ["ENV_IDS", "PEG_ID", "SHIP_ID", "register_envs"]

PEG_ID = "teleop/PegInsertion-v0"
SHIP_ID = "teleop/ShipSteering-v0"
ENV_IDS = (PEG_ID, SHIP_ID)

_ENTRY_POINTS = {PEG_ID: "teleop.envs.peg:PegInsertionEnv", SHIP_ID: "teleop.envs.ship:ShipSteeringEnv"}


def register_envs() -> None:
    """Register the environments with gymnasium (again is harmless).

    Only names are registered; nothing heavy (MuJoCo) is imported until an
    environment is made. Imports ``gymnasium.envs.registration``, not the
    package: it may run while gymnasium's own ``__init__`` is still going.
    """
    from gymnasium.envs.registration import register, registry

    for env_id, entry_point in _ENTRY_POINTS.items():
        if env_id not in registry:
            # The task itself ends a trial at its time limit (truncated), so no TimeLimit wrapper.
            register(id=env_id, entry_point=entry_point, max_episode_steps=None)
