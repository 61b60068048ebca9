"""Parameter sweeps: state points, a signac data space, local and SLURM executors.

- :mod:`.spec`: the sweep file (base config, grid, samples, replicas per job, executor
  options, named scales), validated like a config.
- :mod:`.plan`: state points and jobs (blocks of samples) in the signac data space; a
  job's state point is its run's identity, its folder an ordinary run folder.
- :mod:`.worker`: one job in one process (``taichi-school sweep-job``).
- :mod:`.executor`: the interface of an executor (what runs the jobs); :mod:`.registry`:
  the executors by name (``--executor``).
- :mod:`.local`: K worker processes on this machine; :mod:`.slurm`: SLURM job arrays
  through submitit, checkpointed and requeued at the time limit.
- :mod:`.space`: the data space on disk: made atomically, its lock, the tool's own folder
  ``.taichi-school/`` (the copy of the sweep file), the claims that keep two ``sweep``
  commands from running one job twice.
- :mod:`.jobs` and :mod:`.status`: what each job folder says; the status table.
- :mod:`.cost`: agent-steps and time estimates.

The command line is ``taichi-school sweep`` and ``taichi-school status``
(:mod:`taichi_school.cli.sweep`); :func:`run_sweep` is the same from Python.
"""
from .run import SweepResult, default_sweep_folder, run_sweep

__all__ = ["run_sweep", "SweepResult", "default_sweep_folder"]
