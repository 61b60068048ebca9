"""Everything a run writes, each a :class:`~taichi_school.writers.base.Writer` on a trigger.

- :mod:`.base`: ``Writer``, ``Snapshot`` and the triggers;
- :mod:`.defaults`: the list of writer factories a run uses (add a writer: one module plus
  one entry there);
- :mod:`.h5`: the one HDF5 opener, reopening a file for a resume, the replica table;
- :mod:`.observables_h5`, :mod:`.trajectory_gsd` (writer and the one GSD reader),
  :mod:`.analysis_h5`, :mod:`.movie`: the writers.

This ``__init__`` imports nothing, so reading a GSD file does not load the movie writer.
"""
