"""The air braking unit the seed paper had as hardware, emulated.

Pure cores (no I/O, standard library only): ``bcu`` (brake control state machine and load
weighing), ``pneumatics`` (EP, relay and anti-slip valves, cylinders, ISO 6358 orifices),
``calibration`` (the seat sizes that meet the configured response times), ``wsp``
(wheel-slide protection). ``node`` adapts them to the bench runtime; ``__main__``
runs the process.
"""
