"""Where the package's data lives, whether installed editable or from a wheel."""

from pathlib import Path

__all__ = ["models_dir", "scene_path"]


def models_dir() -> Path:
    """The folder holding the MJCF models (``scene.xml``, ``arm.xml``, ``board.xml``)."""
    here = Path(__file__).resolve().parent
    packaged = here / "models"  # wheels carry models/ inside the package
    if (packaged / "scene.xml").is_file():
        return packaged
    return here.parent / "models"  # editable install: the repository's models/


def scene_path() -> Path:
    """The built-in scene, ``models/scene.xml``."""
    return models_dir() / "scene.xml"
