"""Monte-Carlo evaluation of the runtime on the HIL twin (``swooper-rt eval``).

- :mod:`.sets`: scenario sets (a scenario file, a set file, or a directory).
- :mod:`.randomize`: seeded domain randomisation as scenario perturbations.
- :mod:`.faults`: fault injectors (``setup`` hooks of :func:`~swooper_rt.hil.runner.run_mission`)
  and the fault-campaign file format.
- :mod:`.runner`: trials, the process pool, aggregation.
- :mod:`.report`: Markdown and CSV tables, PNG plots.
- :mod:`.cli`: the ``eval`` subcommand.
"""
