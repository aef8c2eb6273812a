"""Registers the environments when gymnasium is imported, with no import by the user.

Gymnasium 1.0 dropped its plugin loader (the ``gymnasium.envs`` entry point,
which pyproject.toml still declares for older gymnasiums). The wheel ships a
one-line ``teleop_gym.pth`` that imports this module at interpreter start: it
puts a finder on ``sys.meta_path`` that does nothing until ``gymnasium.envs`` is
imported, then calls :func:`teleop.envs.register_envs` right after that module
ran. Cost at start-up: this module and ``teleop.errors``, no numpy, no MuJoCo.
"""

from __future__ import annotations

import importlib.machinery
import sys

_TARGET = "gymnasium.envs"


class _RegisterAfterGymnasium:
    """A meta-path finder that wraps the loader of ``gymnasium.envs`` once."""

    def find_spec(self, name: str, path=None, target=None):  # noqa: ANN001 (importlib's protocol)
        if name != _TARGET:
            return None
        uninstall()
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run = spec.loader.exec_module

        def exec_module(module) -> None:  # noqa: ANN001
            run(module)
            try:
                from teleop.envs import register_envs

                register_envs()
            except Exception:  # never break gymnasium's import; make() will say the id is unknown
                pass

        spec.loader.exec_module = exec_module  # this loader instance serves only this module
        return spec


_FINDER = _RegisterAfterGymnasium()


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (or register now if gymnasium is already loaded)."""
    if _TARGET in sys.modules:
        from teleop.envs import register_envs

        register_envs()
    elif _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)


def uninstall() -> None:
    """Take the finder off ``sys.meta_path``."""
    if _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)


install()
