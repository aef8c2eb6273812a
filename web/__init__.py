"""The browser teleoperation UI (viser + mjviser) around one ``teleop.session.Session``.

``teleop serve`` is the entry point; :class:`TeleopApp` is the app, :class:`WebConfig`
its drawing and serving settings, :func:`serve` the blocking server loop. Only this
package imports viser; ``teleop`` imports it lazily.
"""

from web.app import TeleopApp, WebConfig, serve

__all__ = ["TeleopApp", "WebConfig", "serve"]
