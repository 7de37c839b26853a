"""The live runtime: real event streams in, fused positions out in real time.

``spikefuse run SOURCE`` (:mod:`spikefuse.cli.run_cmd`) wires these pieces together:

- :mod:`~spikefuse.live.sources`: where events (and frames, and the gyro) come from — a camera
  through dv-processing (``dv:`` / ``dv:SERIAL``), a dv-processing network stream
  (``tcp://host:port``), or a recording replayed at its own pace; each source runs receiver
  threads that stamp every batch with its wall-clock receive time;
- :mod:`~spikefuse.live.backlog`: the bounded queue between the receivers and the filter and its
  drop policy (:class:`~spikefuse.live.backlog.BatchQueue`);
- :mod:`~spikefuse.live.clock`: the epoch grid from event timestamps and the mapping of the
  stream's clock to the wall clock (pure functions and a small estimator);
- :mod:`~spikefuse.live.cnn`: the detector in its own process, one inference at a time on the
  newest frame;
- :mod:`~spikefuse.live.runtime`: the loop — SNN per epoch, CNN results handed to the target
  tracker as of their frames with their real latency, one output row per epoch;
- :mod:`~spikefuse.live.sinks`: stdout, CSV and UDP outputs (one JSON line per epoch);
- :mod:`~spikefuse.live.view`: live logging to rerun (``rerun-sdk``) or an ``.rrd`` file.

Nothing here is imported by the rest of the package; dv-processing, torch and rerun are
imported only where they are used.
"""
