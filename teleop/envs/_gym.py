"""What the environment modules share: gymnasium itself (or a one-line way to get it) and the GL backend."""

from __future__ import annotations

import os
import sys

from teleop.errors import ConfigError

__all__ = ["INSTALL_HINT", "MissingGymnasium", "choose_offscreen_gl", "require_gymnasium"]

INSTALL_HINT = "pip install 'gymnasium>=1.0' 'minari[hdf5]>=0.5' (the package's gym extra: pip install -e '.[gym]')"
"""How to get what the environments and ``teleop export`` need."""


class MissingGymnasium(ConfigError, ImportError):
    """gymnasium (or minari) is not installed: an ImportError to Python, one line to the command."""


def require_gymnasium(what: str = "teleop's Gymnasium environments"):
    """The gymnasium module, or :class:`MissingGymnasium` naming how to install it (one line)."""
    try:
        import gymnasium
    except ImportError:
        raise MissingGymnasium(f"{what} need gymnasium, which is not installed: {INSTALL_HINT}") from None
    return gymnasium


def choose_offscreen_gl() -> str | None:
    """Set ``MUJOCO_GL=egl`` for offscreen frames on a Linux machine without a display.

    MuJoCo picks its OpenGL backend when it is first imported, so this only helps
    before that; the environment modules call it at import, before they import
    MuJoCo. A choice already in the environment is kept. Returns the backend in force.
    """
    if ("mujoco" not in sys.modules and sys.platform.startswith("linux")
            and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("MUJOCO_GL", "egl")
    return os.environ.get("MUJOCO_GL")
