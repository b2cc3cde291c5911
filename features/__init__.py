"""The data layer: table schemas, raw readers, GNSS geometry and corrections, least squares,
labelling, feature assembly, sequence windows and the synthetic urban generator.

- ``readers/``: one module per raw file format and the registry of catalog readers
  (``readers.READERS``: what each needs, where its function lives);
- ``synthetic/``: the generated urban drives (city, orbits, ray tracing, drive);
- flat modules: schemas and tables, constants, geometry, ephemerides (GPS, BeiDou, Galileo,
  GLONASS), atmospheric corrections, preprocessing, WLS, labels, features, windows.

Pure functions over tables; imports nothing else of ours.
"""
