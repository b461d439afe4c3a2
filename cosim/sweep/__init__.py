"""``cosim sweep``: many runs of one system, as a table, a gate and figures.

The parts, each in its own module:

- :mod:`.point`: what travels between them: a :class:`~.point.PointTask` to run and
  the :class:`~.point.PointResult` that comes back; the status names.
- :mod:`.spec`: the study (axes on the command line or in TOML) and its points.
- :mod:`.sampling`: seeded random draws and SALib's Sobol'/Morris designs and indices.
- :mod:`.worker`, :mod:`.local`, :mod:`.cluster`: running points in worker processes
  (spawned, reused, recycled, crash- and hang-isolated), locally or on Dask.
- :mod:`.table`: the CSV (valid after every row), Parquet, ``--resume``.
- :mod:`.gates`, :mod:`.report`, :mod:`.figures`: ``--fail-if``, JUnit XML, the
  Markdown summary and the figures.
"""
