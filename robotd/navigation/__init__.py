"""Navigation in the corridor on the fused pose (docs/navigation.md): pure code, no I/O, no clock.

- :mod:`.tasks`: the tasks, a goal's wire form parsed and validated (``parse_goal``), and back;
- :mod:`.guard`: whether the localisation is good enough to drive on (``LocalisationGuard``);
- :mod:`.follower`: the path follower on a straight line; :mod:`.profile`: speed profiles and the
  rate limiter; :mod:`.motions`: drive, turn (with the settle phase), hold;
- :mod:`.navigator`: the goal's state machine and its events (``Navigator``).
"""
