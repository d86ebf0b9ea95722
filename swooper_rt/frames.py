"""Frames, units and the physical constants every part of the runtime shares.

- World: the mocap frame, right-handed, z up (m). Body: FLU (x forward, y left, z up).
- Quaternions scalar-first ``(w, x, y, z)``, body -> world; Euler angles ZYX, reported as
  ``(roll, pitch, yaw)`` in rad (helpers in :mod:`swooper_rt.rotations`).
- SI inside the runtime; Betaflight's units (µs, deg/s, LSB) only in
  :mod:`swooper_rt.betaflight`.
"""

from __future__ import annotations

from typing import Final

GRAVITY: Final = 9.80665
"""Standard gravity (m/s^2): a level accelerometer at rest reads +GRAVITY on body z."""
