"""The executors a sweep can run on, by name: the one place that lists them.

:func:`register_executor` adds a subclass of :class:`~.executor.Executor`;
:func:`get_executor` finds one by name (``--executor NAME``); :func:`executor_classes`
lists them in the order they were registered, which is the order of ``--help``, of the
sweep file's sections and of the ``--executor`` choices. The executors of this package,
:class:`~.local.LocalExecutor` and :class:`~.slurm.SlurmExecutor`, are registered when
this module is imported; importing them imports neither submitit nor SLURM's commands.
"""
from __future__ import annotations

import re
from typing import Mapping

from ..errors import UsageError
from .executor import Executor
from .local import LocalExecutor
from .slurm import SlurmExecutor

__all__ = ["register_executor", "unregister_executor", "get_executor", "executor_names",
           "executor_classes", "make_executor", "DEFAULT_EXECUTOR"]

_EXECUTORS: dict = {}
#: What an executor's name may be: it is a command-line choice and a sweep file's key.
NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
#: Setting names taken by ``run_sweep`` and ``reproduce`` themselves (their keywords).
RESERVED_SETTINGS = ("file", "out", "executor", "dry_run", "scale", "rate", "log", "fig", "figure")


def register_executor(cls: type) -> type:
    """Make the executor class ``cls`` known by its name; usable as a class decorator.

    Parameters
    ----------
    cls : type
        A subclass of :class:`~.executor.Executor` with a :attr:`~.executor.Executor.name`
        (lower-case letters, digits and ``_``, a letter first) no other registered
        executor has.

    Returns
    -------
    type
        ``cls``.

    Raises
    ------
    TypeError
        When ``cls`` is not a subclass of :class:`~.executor.Executor`.
    ValueError
        When its name is not valid or already registered, or one of its settings is
        named like a keyword of ``run_sweep``.
    """
    if not (isinstance(cls, type) and issubclass(cls, Executor)):
        raise TypeError(f"{cls!r} is not a subclass of taichi_school.sweep.executor.Executor")
    name = cls.name
    if not isinstance(name, str) or not NAME.match(name):
        raise ValueError(f"{cls.__name__}.name = {name!r}: an executor's name is lower-case letters, "
                         "digits and _, a letter first (it is an --executor choice and a sweep file key)")
    if name in _EXECUTORS:
        raise ValueError(f"an executor named {name!r} is registered already "
                         f"({_EXECUTORS[name].__module__}.{_EXECUTORS[name].__qualname__}); "
                         "unregister_executor() it first to replace it")
    taken = sorted(set(cls.setting_names()) & set(RESERVED_SETTINGS))
    if taken:
        raise ValueError(f"{cls.__name__}: setting(s) {', '.join(taken)} are the sweep command's own")
    dests = {a.flag: (a.dest, other) for other in _EXECUTORS.values() for a in other.arguments}
    for a in cls.arguments:
        dest, other = dests.get(a.flag, (a.dest, None))
        if dest != a.dest:  # one flag, one setting: the command line sets it for both
            raise ValueError(f"{cls.__name__}: {a.flag} sets {a.dest!r}, but {other.name}'s "
                             f"{a.flag} sets {dest!r}")
    _EXECUTORS[name] = cls
    return cls


def unregister_executor(name: str) -> type:
    """Forget the executor ``name``; returns its class.

    Raises
    ------
    UsageError
        When no executor of that name is registered (the message lists those that are).
    """
    cls = get_executor(name)
    del _EXECUTORS[name]
    return cls


def executor_classes() -> tuple:
    """The registered executor classes, in the order they were registered."""
    return tuple(_EXECUTORS.values())


def executor_names() -> tuple:
    """The names of the registered executors, in the order they were registered."""
    return tuple(_EXECUTORS)


def get_executor(name: str) -> type:
    """The executor class registered as ``name``.

    Raises
    ------
    UsageError
        When there is none: the message lists the allowed names.
    """
    try:
        return _EXECUTORS[name]
    except (KeyError, TypeError):
        raise UsageError(f"--executor {name!r}: choose one of {', '.join(_EXECUTORS)}") from None


def make_executor(name: str, settings: Mapping | None = None) -> Executor:
    """An instance of the executor ``name`` with those of ``settings`` that are its own.

    Parameters
    ----------
    name : str
        A registered executor's name.
    settings : mapping, optional
        Setting values by name, of any registered executor (the command line passes the
        values of every executor's flags, None where not given); those of other executors
        are left out.

    Returns
    -------
    Executor

    Raises
    ------
    UsageError
        For an unknown name, a setting no registered executor has (naming the settings
        there are) or one the executor refuses.
    """
    cls = get_executor(name)
    settings = dict(settings or {})
    known = {s for c in _EXECUTORS.values() for s in c.setting_names()}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise UsageError(f"no executor setting {', '.join(unknown)}; the settings: "
                         + "; ".join(f"{c.name}: {', '.join(c.setting_names()) or 'none'}"
                                     for c in _EXECUTORS.values()))
    own = set(cls.setting_names())
    return cls(**{k: v for k, v in settings.items() if k in own})


register_executor(LocalExecutor)
register_executor(SlurmExecutor)

#: The executor of ``taichi-school sweep`` and ``reproduce`` without ``--executor``.
DEFAULT_EXECUTOR = LocalExecutor.name
