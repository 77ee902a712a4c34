"""MCAP logs of runs: written for Foxglove, read back for analysis, crash safe.

* :mod:`twsbr_mj.log.writer` - :class:`~twsbr_mj.log.writer.McapLogger`, the
  runner observer that writes a log (the only module that writes MCAP);
* :mod:`twsbr_mj.log.reader` - :func:`~twsbr_mj.log.reader.read_episode` /
  :func:`~twsbr_mj.log.reader.read_log`: a log back into the runner's arrays;
* :mod:`twsbr_mj.log.recover` - a ``.part`` left by a killed run -> valid MCAP;
* :mod:`twsbr_mj.log.scene` - frames and primitives of the 3D view from the MJCF;
* :mod:`twsbr_mj.log.encoding` - the message schemas and their fast encoders;
* :mod:`twsbr_mj.log.layout` - the Foxglove layout (``foxglove_layout.json``);
* :mod:`twsbr_mj.log.report` and :mod:`twsbr_mj.log.cli` - ``twsbr report`` and
  ``twsbr recover``.

Importing this package imports neither the Foxglove SDK nor mcap.
"""
