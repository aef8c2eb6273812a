"""teleop: a MuJoCo teleoperation simulator with a supervised actor-critic learner.

Implements Rosenstein & Barto, "Supervised Learning Combined with an
Actor-Critic Architecture" (UMass TR 02-41, 2002).
"""

from teleop.errors import ConfigError, ModelError, RecordingError, TeleopError

__version__ = "0.1.0"

__all__ = ["ConfigError", "ModelError", "RecordingError", "TeleopError", "__version__"]
