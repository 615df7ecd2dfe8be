"""
The run record: what the package keeps of a run, and the one place that knows it.

In this package "record" means one thing: a run's record, the run folder
the monitor writes (``<out_dir>/run<id>/``).  What the plant sends on
``/delaystab/applied`` are *applied controls* (entries of
``[t_applied, t_source, t_arrival]`` and a control), not records.

- :mod:`.folder`: the run folder's layout, written (``RunRecord``, safe on
  a full disk) and read (config, trajectory, applied controls, switches,
  events, summary); no other module opens its files.
- :mod:`.ingest`: what a record takes from the loop's messages
  (``RunIngest``), driven live by the monitor node and, from a bag, by
  :mod:`.bag`; one set of rules and one summary for both.
- :mod:`.replay`: a summary recomputed from a run folder on disk, a replay
  figure.
- :mod:`.bag`: the bags the bag_recorder writes, read back, summarized and
  exported as a run folder.
- :mod:`.jsonfile`: the JSON formatting every file and message uses.
"""
