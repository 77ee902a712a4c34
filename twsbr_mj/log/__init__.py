"""MCAP logs of runs: written for Foxglove, read back for analysis, crash safe.

* :mod:`twsbr_mj.log.writer` - :class:`~twsbr_mj.log.writer.McapLogger`, the
  runner observer that writes a log (the only module that writes a log);
* :mod:`twsbr_mj.log.blocks` - the exact run record as Arrow blocks;
* :mod:`twsbr_mj.log.encoding` - the viewer channels' schemas (derived from
  the record's declaration) and their bulk encoders;
* :mod:`twsbr_mj.log.batch` - a flush's messages of one channel as one buffer
  of MCAP records;
* :mod:`twsbr_mj.log.mcapfile` - the file writer: batches into chunks in one
  call each, the summary;
* :mod:`twsbr_mj.log.reader` - :func:`~twsbr_mj.log.reader.read_record` /
  :func:`~twsbr_mj.log.reader.read_log`: a log back into its run record;
* :mod:`twsbr_mj.log.scan` - walking an MCAP file record by record (for
  ``.part`` and damaged files); the lowest room, below reader and recover;
* :mod:`twsbr_mj.log.recover` - a ``.part`` left by a killed run, or a damaged
  log -> valid MCAP, with what was lost;
* :mod:`twsbr_mj.log.lifecycle` - ``NAME.mcap.part``, its lock, the rename;
* :mod:`twsbr_mj.log.provenance` - versions, git, the writing process;
* :mod:`twsbr_mj.log.scene` - frames and primitives of the 3D view from the MJCF;
* :mod:`twsbr_mj.log.layout` - the Foxglove layout (``foxglove_layout.json``);
* :mod:`twsbr_mj.log.metajson` - standard, exact JSON text of the metadata values;
* :mod:`twsbr_mj.log.live` - ``twsbr run --live``: the Foxglove SDK's WebSocket
  server on a logger's channels, and pacing to real time;
* :mod:`twsbr_mj.log.report` and :mod:`twsbr_mj.log.cli` - ``twsbr report`` and
  ``twsbr recover``.

Importing this package imports neither the Foxglove SDK nor mcap.
"""
