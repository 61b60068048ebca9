"""The writer framework: triggers, :class:`Writer`, and what the loop hands a writer.

As in HOOMD-blue's ``hoomd.write``: every output of a run is a writer on a trigger of
the step number. The run loop (:mod:`taichi_school.run.loop`) knows writers only through
this module and the list in :mod:`taichi_school.writers.defaults`.
"""
from __future__ import annotations

import bisect
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: What ``next_after`` returns for a trigger that never fires again.
NEVER = sys.maxsize

# --------------------------------------------------------------------------- triggers


class Trigger:
    """A rule on the step number (as ``hoomd.trigger.Trigger``).

    ``trigger(step)`` says whether it fires at ``step``; ``trigger.next_after(step)`` is
    the first step > ``step`` at which it fires (:data:`NEVER` when none), so the loop
    can step straight there. ``trigger.anchored(start)`` is the trigger a run starting
    at step ``start`` uses: the same, except that rules relative to the run's start (a
    :class:`Periodic` with phase 0) are moved to it. ``a | b`` is ``Or(a, b)``.
    """

    def __call__(self, step: int) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def next_after(self, step: int) -> int:  # pragma: no cover - interface
        """The first step > ``step`` at which the trigger fires.

        Parameters
        ----------
        step : int
            A step number.

        Returns
        -------
        int
            That step, or :data:`NEVER` when the trigger never fires again.
        """
        raise NotImplementedError

    def anchored(self, start_step: int) -> "Trigger":
        """The trigger a run starting at step ``start_step`` uses.

        Parameters
        ----------
        start_step : int
            The run's first step.

        Returns
        -------
        Trigger
            The same, except that rules relative to the run's start are moved to it
            (this default: ``self``).
        """
        return self

    def __or__(self, other: "Trigger") -> "Or":
        return Or(self, other)


@dataclass(frozen=True)
class Periodic(Trigger):
    """Fires at steps ``phase + k * period`` (k = 0, 1, ...), like HOOMD's
    ``hoomd.trigger.Periodic``.

    Parameters
    ----------
    period : int
        Steps between firings, >= 1.
    phase : int, optional
        The first step it fires at. Phase 0 means "from the run's first step":
        :meth:`anchored` moves it there (records at ``t = 0, every, 2 every, ...``).

    Raises
    ------
    ValueError
        When ``period`` < 1.
    """
    period: int
    phase: int = 0

    def __post_init__(self):
        if int(self.period) < 1:
            raise ValueError(f"trigger period must be >= 1 step, got {self.period}")

    def __call__(self, step: int) -> bool:
        return step >= self.phase and (step - self.phase) % self.period == 0

    def next_after(self, step: int) -> int:
        """The first step > ``step`` at which the trigger fires."""
        if step < self.phase:
            return self.phase
        return step + self.period - (step - self.phase) % self.period

    def anchored(self, start_step: int) -> "Periodic":
        """This trigger with phase 0 moved to ``start_step`` (any other phase kept)."""
        return Periodic(self.period, int(start_step)) if self.phase == 0 else self


@dataclass(frozen=True, init=False)
class AtSteps(Trigger):
    """Fires at the listed (absolute) steps.

    Parameters
    ----------
    steps : iterable of int, optional
        The steps; duplicates are dropped and the rest sorted.
    """
    steps: tuple

    def __init__(self, steps=()):
        object.__setattr__(self, "steps", tuple(sorted({int(s) for s in steps})))

    def __call__(self, step: int) -> bool:
        i = bisect.bisect_left(self.steps, step)
        return i < len(self.steps) and self.steps[i] == step

    def next_after(self, step: int) -> int:
        i = bisect.bisect_right(self.steps, step)
        return self.steps[i] if i < len(self.steps) else NEVER


@dataclass(frozen=True)
class After(Trigger):
    """Fires where ``trigger`` fires, from step ``step`` on (``step`` included).

    Parameters
    ----------
    step : int
        The first step it may fire at.
    trigger : Trigger
        The rule from there on.
    """
    step: int
    trigger: Trigger

    def __call__(self, step: int) -> bool:
        return step >= self.step and self.trigger(step)

    def next_after(self, step: int) -> int:
        return self.trigger.next_after(max(step, self.step - 1))

    def anchored(self, start_step: int) -> "After":
        """The same ``step`` with ``trigger`` anchored at ``start_step``."""
        return After(self.step, self.trigger.anchored(start_step))


@dataclass(frozen=True, init=False)
class Or(Trigger):
    """Fires where any of ``triggers`` fires.

    Parameters
    ----------
    *triggers : Trigger
        The rules; none: never fires.
    """
    triggers: tuple

    def __init__(self, *triggers: Trigger):
        object.__setattr__(self, "triggers", tuple(triggers))

    def __call__(self, step: int) -> bool:
        return any(t(step) for t in self.triggers)

    def next_after(self, step: int) -> int:
        return min((t.next_after(step) for t in self.triggers), default=NEVER)

    def anchored(self, start_step: int) -> "Or":
        """Every one of ``triggers`` anchored at ``start_step``."""
        return Or(*(t.anchored(start_step) for t in self.triggers))


# --------------------------------------------------------------------------- what a writer is handed

@dataclass
class RunContext:
    """What :meth:`Writer.open` is handed.

    Parameters
    ----------
    cfg : RunConfig
        The run's config.
    folder : pathlib.Path
        The run folder.
    sim : Simulation
        The :class:`~taichi_school.engine.simulation.Simulation`.
    meta : dict
        run.json as a dict, which the writer may extend; it is written after every
        writer opened.
    """
    cfg: object
    folder: Path
    sim: object
    meta: dict


@dataclass
class Snapshot:
    """The state at one step, handed to every writer whose trigger fires there.

    Parameters
    ----------
    step : int
        The step number.
    time : float
        The simulated time [tau0], ``t = t_origin + (step - step_origin) dt``, from
        integer steps, so a resumed run records the same values.
    state : dict of str to numpy.ndarray
        :meth:`Simulation.state`, arrays of shape (R, N, ...) (positions in r_e,
        velocities in r_e/tau0). ``state["neighbour_count"]`` is |L_i| at the start of
        the step that led here (for the first record: of the initial state itself).
    cfg : RunConfig
        The run's config.
    sim : Simulation
        The simulation.
    cache : dict, optional
        Lets writers share work done on this snapshot (the observables writer leaves
        its values in ``cache["observables"]``).
    """
    step: int
    time: float
    state: dict
    cfg: object
    sim: object
    cache: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- writers

class Writer:
    """Base class of everything a run writes on a trigger.

    A subclass sets the class attributes ``name`` (unique in a run: the checkpoint
    stores ``records_<name>`` and run.json ``records.<name>``, ``files.<name>`` and
    ``timing.writers_s.<name>``; ``--force`` removes only the files run.json lists, from
    ``output_paths()``), passes its :class:`Trigger` to ``__init__`` and
    implements ``open`` and ``write``; everything else has a default.

    The loop calls, in this order:

    0. ``planned_paths()`` and ``appended_paths()``, before anything is written: the
       run refuses to start where one of those files is a link (see
       :func:`taichi_school.run.folder.refuse_links`);
    1. ``restore_state(state)`` (resume only): the arrays ``checkpoint_state``
       returned when the checkpoint was written (an empty dict when it holds none);
       then ``prepare(ctx, resume_count)`` of every writer before the first ``open``:
       every check that can refuse the run, reading only, so a refusal changes nothing;
    2. ``open(ctx, resume_count)`` with a :class:`RunContext`, after ``trigger`` was
       replaced by ``trigger.anchored(run start step)``: ``resume_count`` None starts
       new files; an int means "continue: keep exactly that many records" (truncate the
       rest) or raise :class:`~taichi_school.errors.RunError` if fewer exist;
    3. ``write(snap)`` at every step where ``trigger`` fires: write one record of the
       :class:`Snapshot`, increment ``count`` and add the wall time spent to ``seconds``;
    4. ``checkpoint_state()`` with every checkpoint: arrays (``dict[str, ndarray]``)
       that a resume must hand back (an accumulator's state), stored beside
       ``records_<name>`` as ``state_<name>__<key>``; ``flush()`` before the last one;
    5. ``close(meta)`` with the final run.json dict (also after a failure);
    6. ``summary()`` after a completed run: lines for the user.

    Reported in run.json: ``output_paths()`` (``files.<name>``, relative to the
    run folder; a writer may also set ``meta["files"][name]`` itself in ``open``),
    ``seconds`` (``timing.writers_s.<name>``) and ``session_timing()`` (seconds added
    to ``timing``, summed over writers and sessions, e.g. ``observing_s``).

    A new writer is one module with its class and a factory
    ``f(cfg, folder) -> Writer | None`` (None: off for this config), plus one entry in
    :data:`taichi_school.writers.defaults.DEFAULT_WRITERS`. Its docstring says, as
    those of ``hoomd.write``, the files it writes, their datasets with shapes (T, R,
    ...) and units, its trigger and what a resume does to the files::

        class Counter(Writer):
            name = "counter"
            def __init__(self, folder):
                super().__init__(Periodic(100))
                self.path = Path(folder) / "counter.txt"
            def open(self, ctx, resume_count):
                ...                             # create, or keep resume_count records
            def write(self, snap):
                ...                             # append a line for snap.step
                self.count += 1

        def counter_writer(cfg, folder):
            return Counter(folder)

    Parameters
    ----------
    trigger : Trigger
        When :meth:`write` is called.
    """
    name = "writer"

    def __init__(self, trigger: Trigger):
        self.trigger = trigger
        self.count = 0
        self.seconds = 0.0

    # ------------------------------------------------------------ lifecycle
    def prepare(self, ctx: RunContext, resume_count: int | None) -> None:
        """Every check that can refuse :meth:`open`, done for all writers before any
        writer opens, so that a refused resume or extension leaves every file as it
        was: it reads, never writes.

        Parameters
        ----------
        ctx : RunContext
            The run.
        resume_count : int or None
            As for :meth:`open`.

        Raises
        ------
        RunError
            When :meth:`open` could not continue the files (default: no check).
        """

    def open(self, ctx: RunContext, resume_count: int | None) -> None:  # pragma: no cover
        """Create the writer's files, or continue them for a resume.

        Parameters
        ----------
        ctx : RunContext
            The run.
        resume_count : int or None
            None starts new files; an int keeps exactly that many records (truncating
            the rest).

        Raises
        ------
        RunError
            When fewer than ``resume_count`` records exist.
        """
        raise NotImplementedError

    def write(self, snap: Snapshot) -> None:  # pragma: no cover - interface
        """Write one record of ``snap``, increment ``count`` and add the wall time to
        ``seconds``.

        Parameters
        ----------
        snap : Snapshot
            The state at a step where the trigger fires.
        """
        raise NotImplementedError

    def flush(self) -> None:
        """Push what is written to disk (before the last checkpoint; default: nothing)."""
        pass

    def close(self, meta: dict | None = None) -> None:
        """Finish the files (also after a failure; default: nothing).

        Parameters
        ----------
        meta : dict, optional
            The final run.json dict.
        """
        pass

    # ------------------------------------------------------------ checkpoints
    def checkpoint_state(self) -> dict:
        """Arrays a resume needs besides ``count``.

        Returns
        -------
        dict of str to numpy.ndarray
            Stored in the checkpoint as ``state_<name>__<key>`` (default: empty).
        """
        return {}

    def restore_state(self, state: dict) -> None:
        """Take the arrays of :meth:`checkpoint_state` back (before :meth:`open`).

        Parameters
        ----------
        state : dict of str to numpy.ndarray
            What :meth:`checkpoint_state` returned; empty when the checkpoint holds none.
        """

    # ------------------------------------------------------------ reporting
    def output_paths(self) -> list[Path]:
        """The files this writer writes in this session.

        Returns
        -------
        list of pathlib.Path
            run.json's ``files.<name>`` (default: none).
        """
        return []

    def planned_paths(self) -> list[Path]:
        """Every file this writer may create, rewrite or replace in this session
        (temporary files with fixed names included), known before :meth:`open`: the
        run refuses to start when one is a symbolic link or not a regular file.

        Returns
        -------
        list of pathlib.Path
            Default: :meth:`output_paths`.
        """
        return self.output_paths()

    def appended_paths(self) -> list[Path]:
        """Those of :meth:`planned_paths` written in place (appended to, truncated)
        rather than replaced by a rename: the run refuses also a hard link there.

        Returns
        -------
        list of pathlib.Path
            Default: :meth:`output_paths`.
        """
        return self.output_paths()

    def session_timing(self) -> dict:
        """Seconds of this session to add to run.json ``timing``.

        Returns
        -------
        dict of str to float
            Key of ``timing`` -> seconds [s] (default: empty).
        """
        return {}

    def summary(self) -> list[str]:
        """Lines for the user at the end of a completed run.

        Returns
        -------
        list of str
            Default: none.
        """
        return []


def check_names(writers) -> None:
    """Check that the writers' names are unique (they key the checkpoint).

    Parameters
    ----------
    writers : iterable of Writer

    Raises
    ------
    ValueError
        When two writers share a name.
    """
    names = [w.name for w in writers]
    if len(set(names)) != len(names):
        raise ValueError(f"writer names must be unique, got {names}")
