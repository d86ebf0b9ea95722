"""The HIL twin: pybullet drone + gripper + object + table, simulated Betaflight, sensors, events.

Entry points: :class:`swooper_rt.hil.twin.Twin` (the facade),
:mod:`swooper_rt.hil.drivers` (twin-backed drivers), :mod:`swooper_rt.hil.scenario`
(scenario files). Needs the ``hil`` extra (pybullet); see docs/hil.md.
"""
