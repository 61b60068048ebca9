"""The run-folder format: the one home of what a run folder holds and how it is read.

A run folder holds

- ``run.json`` (:data:`RUN_JSON`): what the run records about itself, format
  :data:`RUN_FORMAT` (read also: :data:`OLD_RUN_FORMATS`); read with
  :func:`read_run_json`, written with :func:`write_json_atomic`; beside it, while the
  run goes on, the reserve :data:`RUN_JSON_RESERVE`;
- ``config.yaml`` (:data:`CONFIG_YAML`): the resolved config (:func:`write_config_yaml`);
- ``checkpoint.npz`` (:data:`CHECKPOINT`): a state file with every writer's record
  count and accumulator state;
- ``.lock`` (:data:`LOCK`), while a run holds the folder;
- ``observables.h5`` (:data:`OBSERVABLES_H5`, format :data:`OBSERVABLES_FORMAT`) and,
  when the config asks for online measurements, ``analysis.h5`` (:data:`ANALYSIS_H5`,
  format :data:`ANALYSIS_FORMAT`, a group per name of :data:`MEASUREMENTS`); both
  opened for reading with :func:`open_h5`;
- the GSD trajectories (:func:`trajectory_paths`), read with :class:`TrajectoryReader`;
- the pictures (:func:`picture_names`): movie, latest and snapshot PNGs;
- in a sweep job, the job's signac files (:data:`SIGNAC_PREFIX`).

This package imports only the leaves of the package (errors, files) and engine- or
config-level code, so that the analysis, the pictures, the sweeps and the command
line read run folders through it without importing the run loop or the writers.
"""
from .h5 import open_h5
from .names import (
    ANALYSIS_FORMAT,
    ANALYSIS_H5,
    CHECKPOINT,
    CONFIG_YAML,
    LOCK,
    MEASUREMENTS,
    OBSERVABLES_FORMAT,
    OBSERVABLES_H5,
    OLD_RUN_FORMATS,
    RUN_FILES,
    RUN_FORMAT,
    RUN_FORMATS,
    RUN_JSON,
    RUN_JSON_RESERVE,
    SIGNAC_PREFIX,
    picture_names,
    time_text,
    trajectory_paths,
)
from .runjson import RESERVE_BYTES, now_iso, read_run_json, write_config_yaml, write_json_atomic
from .trajectory import TrajectoryFrame, TrajectoryReader

__all__ = ["ANALYSIS_FORMAT", "ANALYSIS_H5", "CHECKPOINT", "CONFIG_YAML", "LOCK", "MEASUREMENTS",
           "OBSERVABLES_FORMAT", "OBSERVABLES_H5", "OLD_RUN_FORMATS", "RUN_FILES", "RUN_FORMAT",
           "RUN_FORMATS", "RUN_JSON", "RUN_JSON_RESERVE", "SIGNAC_PREFIX", "RESERVE_BYTES",
           "picture_names", "time_text", "trajectory_paths", "now_iso", "read_run_json",
           "write_config_yaml", "write_json_atomic", "open_h5", "TrajectoryFrame",
           "TrajectoryReader"]
