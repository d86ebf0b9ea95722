"""Everything swooper-rt knows about Betaflight, in one package.

- :mod:`~swooper_rt.betaflight.channels`: the RC channel range and its one clamp (µs);
- :mod:`~swooper_rt.betaflight.msp`: the MSP v1/v2 codec (pure; commands, payloads);
- :mod:`~swooper_rt.betaflight.rates`: the five rate curves (``fc/rc.c``), forward and inverse,
  and stick scaling;
- :mod:`~swooper_rt.betaflight.throttle`: the throttle channel <-> mixer throttle curve;
- :mod:`~swooper_rt.betaflight.rc`: collective throttle + FLU body rates <-> RC channels (the
  command side's axes and signs), the channel map;
- :mod:`~swooper_rt.betaflight.transport`: MSP requests over a serial device or socket, one in
  flight at a time;
- :mod:`~swooper_rt.betaflight.link`: :class:`~swooper_rt.betaflight.link.BetaflightLink`,
  the flight-controller driver over MSP (handshake, scheduler; the sensor side's units and
  signs);
- :mod:`~swooper_rt.betaflight.sitl`: the real 4.6 firmware as SITL (process, host lock,
  UDP state bridge, provisioning).

Units: µs on channels, deg/s for rate setpoints, Betaflight's axes; SI and body FLU
everywhere else in the runtime. docs/betaflight.md holds the measured facts.
"""
