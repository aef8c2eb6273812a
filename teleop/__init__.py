"""teleop: a MuJoCo teleoperation simulator with a supervised actor-critic learner.

Implements Rosenstein & Barto, "Supervised Learning Combined with an
Actor-Critic Architecture" (UMass TR 02-41, 2002).
"""

from teleop.errors import ConfigError, ModelError, RecordingError, TeleopError

__version__ = "0.1.0"

DISTRIBUTION = "teleop-sac"
"""The name this package is installed under (``pip install teleop-sac``; "teleop" on PyPI is
another project). The import package and the command are ``teleop``."""

__all__ = ["ConfigError", "DISTRIBUTION", "ModelError", "RecordingError", "TeleopError", "__version__"]
