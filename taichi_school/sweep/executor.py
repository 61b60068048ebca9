"""The executor interface: what runs a sweep's jobs, as one class in one module.

An executor is a subclass of :class:`Executor` that says

- its :attr:`~Executor.name` (the value of ``--executor`` and the key of its section in a
  sweep file) and a one-line :attr:`~Executor.help`;
- its :attr:`~Executor.Options`: the sweep file's section of that name, a pydantic model
  (subclass :class:`ExecutorOptions`; None: the executor has no section);
- its :attr:`~Executor.arguments`: the command-line flags of ``taichi-school sweep`` and
  ``reproduce`` that reach it (:class:`Argument`); a flag whose setting names a key of
  its section overrides the file's value;
- :meth:`~Executor.submit`: run (or queue) a list of jobs;
- :meth:`~Executor.states`: what it knows of the jobs it was handed, for ``status``
  (and so that a job still queued is not handed over twice);
- :meth:`~Executor.cancel`: stop jobs it runs.

:func:`taichi_school.sweep.registry.register_executor` makes it known: ``run_sweep``,
the command line (``--executor`` choices and one option group per executor),
``status`` and ``reproduce`` then find it by name. A minimal executor that runs
each job in this process, one after the other::

    from taichi_school.sweep.executor import Executor, Submission
    from taichi_school.sweep.registry import register_executor
    from taichi_school.sweep.worker import run_job

    @register_executor
    class InProcess(Executor):
        name = "inprocess"
        help = "each job in this process, one after the other"

        def submit(self, plan, jobs, log):
            codes = [run_job(job.path, threads=1) for job in jobs]
            return Submission(exit_code=max(codes, default=0))

Executors of this package: :mod:`.local` (worker processes on this machine) and
:mod:`.slurm` (SLURM job arrays through submitit).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Optional, Sequence

from pydantic import BaseModel, ConfigDict

from ..errors import UsageError

__all__ = ["Executor", "ExecutorOptions", "Argument", "QueueState", "Submission"]


class ExecutorOptions(BaseModel):
    """The base of an executor's section of a sweep file: unknown keys are refused (each
    problem a line naming its key, as for the rest of the file) and the values are frozen.
    Its fields and their defaults are the section's keys."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Argument:
    """One command-line flag of an executor.

    Parameters
    ----------
    flag : str
        The flag, e.g. ``"--time-min"``.
    dest : str, optional
        The name of its setting (default: the flag without its leading dashes, ``-`` as
        ``_``: ``time_min``). When it names a field of the executor's
        :attr:`Executor.Options`, a value given (not None) overrides the sweep file's.
    **kwargs
        Passed to :meth:`argparse.ArgumentParser.add_argument` as they are: ``type``,
        ``metavar``, ``help``, ``choices``, ``default``, ``action`` ...
    """

    def __init__(self, flag: str, *, dest: str | None = None, **kwargs: Any):
        self.flag = str(flag)
        self.dest = dest or self.flag.lstrip("-").replace("-", "_")
        self.kwargs = dict(kwargs)

    @property
    def default(self) -> Any:
        """The setting's value when neither the command line nor the caller gives one:
        ``default``, else False for a ``store_true`` flag, else None."""
        if "default" in self.kwargs:
            return self.kwargs["default"]
        return False if self.kwargs.get("action") == "store_true" else None

    def add_to(self, group) -> None:
        """Add the flag to ``group`` (an argparse parser or argument group)."""
        group.add_argument(self.flag, dest=self.dest, **self.kwargs)

    def __repr__(self) -> str:
        return f"Argument({self.flag!r}, dest={self.dest!r})"


@dataclass(frozen=True)
class QueueState:
    """What an executor knows of one job it was handed, beside the job's run folder.

    Attributes
    ----------
    state : str
        The executor's own word for it (SLURM's ``PENDING``, ``RUNNING``, ``FAILED`` ...).
    active : bool
        The job is queued or running there: it will run, so it is not handed over again.
    ended : bool
        It ended there without a result (failed, cancelled, out of time before a
        checkpoint ...): ``status`` counts a job that did not start, or that stopped
        before its end, as failed.
    label : str
        How ``status`` names it in the reason of such a failure (``"SLURM job"`` gives
        ``SLURM job ended CANCELLED before the run started``).
    """

    state: str
    active: bool = False
    ended: bool = False
    label: str = "job"


@dataclass
class Submission:
    """What :meth:`Executor.submit` did.

    Attributes
    ----------
    exit_code : int
        0 when every job handed over ran to completion or was queued; 1 when one failed;
        128 + the signal's number after SIGINT or SIGTERM.
    ids : list of str
        The executor's ids of the jobs it queued (SLURM job ids), in the order of ``jobs``;
        empty for an executor that keeps none.
    finished : bool
        Whether the jobs have ended when :meth:`Executor.submit` returns (so that the
        status table is final and a figure can be drawn); False for jobs left queued.
    """

    exit_code: int = 0
    ids: list = field(default_factory=list)
    finished: bool = True


class Executor:
    """The base of every executor (see the module).

    An instance holds the settings of one command: ``Executor(**settings)``, a value for
    any of the :attr:`arguments` (by their ``dest``); the others take their default.
    ``Executor()`` must work: ``status`` asks every registered executor for
    :meth:`states` with no settings.

    Parameters
    ----------
    **settings
        Values by setting name (:attr:`Argument.dest`).

    Raises
    ------
    UsageError
        For a setting that is not one of the executor's, or one that :meth:`check` refuses.
    """

    #: The value of ``--executor`` and the key of the executor's section of a sweep file.
    name: ClassVar[str] = ""
    #: One line for ``--help`` (``--executor NAME``: what it does).
    help: ClassVar[str] = ""
    #: The sweep file's section of the executor (a subclass of :class:`ExecutorOptions`),
    #: or None for an executor without one.
    Options: ClassVar[Optional[type]] = None
    #: Its command-line flags.
    arguments: ClassVar[Sequence[Argument]] = ()

    def __init__(self, **settings: Any):
        names = self.setting_names()
        unknown = sorted(set(settings) - set(names))
        if unknown:
            raise UsageError(f"--executor {self.name}: no setting {', '.join(unknown)}; its settings: "
                             f"{', '.join(names) or 'none'}")
        self.settings = {a.dest: a.default for a in self.arguments}
        self.settings.update(settings)
        self.check()

    @classmethod
    def setting_names(cls) -> tuple:
        """The names of the executor's settings (the ``dest`` of each of its :attr:`arguments`).

        Returns
        -------
        tuple of str
        """
        return tuple(a.dest for a in cls.arguments)

    def check(self) -> None:
        """Refuse settings that cannot work, before any job is planned (the default
        refuses none).

        Raises
        ------
        UsageError
            Naming the setting (as its flag) and what it must be.
        """

    def options(self, spec) -> Optional[BaseModel]:
        """The executor's section of the sweep file with the settings put over it.

        Parameters
        ----------
        spec : SweepSpec
            The validated sweep file (:func:`taichi_school.sweep.spec.load_sweep_spec`).

        Returns
        -------
        ExecutorOptions or None
            ``spec``'s section named :attr:`name`, each key that a setting of the same name
            gives (not None) replaced by it; None for an executor without :attr:`Options`.
        """
        section = getattr(spec, self.name, None) if self.Options is not None else None
        if section is None:
            return None
        update = {k: v for k, v in self.settings.items()
                  if k in type(section).model_fields and v is not None}
        return section.model_copy(update=update)

    def submit(self, plan, jobs: list, log: Callable[[str], None]) -> Submission:
        """Run or queue ``jobs``.

        Every job has its run folder and its signac document (``job.path``,
        ``job.job.doc``); running one is running its worker,
        ``taichi-school sweep-job JOB_FOLDER`` (:func:`taichi_school.sweep.worker.worker_command`,
        in this process :func:`taichi_school.sweep.worker.run_job`), which starts,
        resumes or extends the run as its folder says. An executor that must know a job
        later (for :meth:`states`, :meth:`cancel`) records what it needs in the job's
        document, under its :attr:`name`.

        Parameters
        ----------
        plan : Plan
            The sweep's plan (:func:`taichi_school.sweep.plan.make_plan`): ``plan.spec``
            (the sweep file: :meth:`options` gives the executor's section),
            ``plan.folder`` (the data space) and ``plan.jobs`` (every job of the sweep).
        jobs : list of Job
            The jobs to run: those of ``plan.jobs`` that are neither completed nor running,
            nor queued here (:meth:`states` says ``active``), in grid order. May be empty.
        log : callable
            ``log(message)`` prints one line of progress for the user.

        Returns
        -------
        Submission
            The exit code, the executor's ids of the jobs and whether they have ended.
        """
        raise NotImplementedError(f"{type(self).__name__}.submit")

    def states(self, jobs: list) -> dict:
        """What the executor knows of ``jobs`` beside their run folders (the default: nothing,
        right for an executor whose jobs leave no trace but in their folders).

        Parameters
        ----------
        jobs : list of signac.job.Job
            Jobs of a sweep's data space (``job.id``, ``job.doc``, ``job.path``), any
            executor's.

        Returns
        -------
        dict
            :class:`QueueState` by signac job id, for the jobs the executor was handed and
            still knows; the others are left out.
        """
        return {}

    def cancel(self, jobs: list) -> list:
        """Stop ``jobs`` where the executor runs them: a job stopped this way keeps its last
        checkpoint, and the next ``sweep`` call resumes it. The default stops nothing, right
        for an executor whose jobs run only while its :meth:`submit` does (Ctrl-C stops them).

        Parameters
        ----------
        jobs : list of signac.job.Job
            Jobs of a sweep's data space, any executor's.

        Returns
        -------
        list of str
            The signac ids of the jobs it asked to stop.
        """
        return []
