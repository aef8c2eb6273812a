"""The browser teleoperation UI (viser + mjviser) around one ``teleop.session.Session``.

- :mod:`web.serving`: ``teleop serve`` (address check, links, signals);
- :mod:`web.app`: :class:`~web.app.TeleopApp` and :class:`~web.app.WebConfig`, with its
  parts :mod:`web.panels` (panels, roles), :mod:`web.inputs` (what inputs do) and
  :mod:`web.render` (the render thread); :mod:`web.scene` holds what is drawn and where;
- :mod:`web.security` (tokens, checked messages), :mod:`web.files` (learners by name);
- :mod:`web.playback` (``teleop replay --serve``), :mod:`web.bench_web`, :mod:`web.bench_soak`.

Only this package imports viser; ``teleop`` imports it lazily.
"""
