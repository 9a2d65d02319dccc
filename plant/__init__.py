"""The real-time train: car body, four wheelsets, Polach adhesion, brake force from cylinder
pressure, toothed-wheel speed sensors.

Pure physics (no I/O, standard library only): ``polach`` (force law), ``adhesion`` (where
and when which adhesion condition holds), ``dynamics`` (the integrator), ``sensor`` (axle
speed measurement). ``node`` adapts them to the bench runtime; ``__main__`` runs the process.
"""
