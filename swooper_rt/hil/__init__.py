"""The simulated worlds the HIL flies: the pybullet twin (drone + gripper + object + table,
simulated Betaflight, sensors, events) and the point-mass plant, both
:class:`~swooper_rt.drivers.plant.Plant` s; the mission runner and its scoring; the wire and
SITL harnesses.

Entry points: :class:`swooper_rt.hil.twin.Twin` (the facade),
:func:`swooper_rt.hil.runner.run_mission` (one mission), :mod:`swooper_rt.hil.scenario`
(scenario files). The twin needs the ``hil`` extra (pybullet); see docs/hil.md.
"""
