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
        raise NotImplementedError

    def anchored(self, start_step: int) -> "Trigger":
        return self

    def __or__(self, other: "Trigger") -> "Or":
        return Or(self, other)


@dataclass(frozen=True)
class Periodic(Trigger):
    """Fires at steps ``phase + k * period`` (k = 0, 1, ...), like HOOMD's
    ``hoomd.trigger.Periodic``. Phase 0 means "from the run's first step":
    :meth:`anchored` moves it there (records at ``t = 0, every, 2 every, ...``)."""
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
        return Periodic(self.period, int(start_step)) if self.phase == 0 else self


@dataclass(frozen=True, init=False)
class AtSteps(Trigger):
    """Fires at the listed (absolute) steps."""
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
    """Fires where ``trigger`` fires, from step ``step`` on (``step`` included)."""
    step: int
    trigger: Trigger

    def __call__(self, step: int) -> bool:
        return step >= self.step and self.trigger(step)

    def next_after(self, step: int) -> int:
        return self.trigger.next_after(max(step, self.step - 1))

    def anchored(self, start_step: int) -> "After":
        return After(self.step, self.trigger.anchored(start_step))


@dataclass(frozen=True, init=False)
class Or(Trigger):
    """Fires where any of ``triggers`` fires."""
    triggers: tuple

    def __init__(self, *triggers: Trigger):
        object.__setattr__(self, "triggers", tuple(triggers))

    def __call__(self, step: int) -> bool:
        return any(t(step) for t in self.triggers)

    def next_after(self, step: int) -> int:
        return min((t.next_after(step) for t in self.triggers), default=NEVER)

    def anchored(self, start_step: int) -> "Or":
        return Or(*(t.anchored(start_step) for t in self.triggers))


# --------------------------------------------------------------------------- what a writer is handed

@dataclass
class RunContext:
    """What :meth:`Writer.open` is handed: the config, the run folder, the
    :class:`~taichi_school.engine.simulation.Simulation` and ``meta`` (run.json as a
    dict, which the writer may extend; it is written after every writer opened)."""
    cfg: object
    folder: Path
    sim: object
    meta: dict


@dataclass
class Snapshot:
    """The state at one step, handed to every writer whose trigger fires there.

    ``state`` is :meth:`Simulation.state` (NumPy arrays, (R, N, ...));
    ``time`` is the simulated time (``t = t_origin + (step - step_origin) dt``,
    from integer steps, so a resumed run records the same values).
    ``state["neighbour_count"]`` is |L_i| at the start of the step that led
    here (for the first record: of the initial state itself). ``cache`` lets
    writers share work done on this snapshot (the observables writer leaves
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
    """
    name = "writer"

    def __init__(self, trigger: Trigger):
        self.trigger = trigger
        self.count = 0
        self.seconds = 0.0

    # ------------------------------------------------------------ lifecycle
    def prepare(self, ctx: RunContext, resume_count: int | None) -> None:
        """Every check that can refuse :meth:`open` (``resume_count`` as there), done
        for all writers before any writer opens, so that a refused resume or extension
        leaves every file as it was: it reads, never writes.

        Raises
        ------
        RunError
            When :meth:`open` could not continue the files (default: no check).
        """

    def open(self, ctx: RunContext, resume_count: int | None) -> None:  # pragma: no cover
        raise NotImplementedError

    def write(self, snap: Snapshot) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def flush(self) -> None:
        pass

    def close(self, meta: dict | None = None) -> None:
        pass

    # ------------------------------------------------------------ checkpoints
    def checkpoint_state(self) -> dict:
        """Arrays a resume needs besides ``count`` (default: none)."""
        return {}

    def restore_state(self, state: dict) -> None:
        """Take the arrays of :meth:`checkpoint_state` back (before :meth:`open`)."""

    # ------------------------------------------------------------ reporting
    def output_paths(self) -> list[Path]:
        """The files this writer writes in this session (run.json ``files.<name>``)."""
        return []

    def planned_paths(self) -> list[Path]:
        """Every file this writer may create, rewrite or replace in this session
        (temporary files with fixed names included), known before :meth:`open`: the
        run refuses to start when one is a symbolic link or not a regular file.
        Default: :meth:`output_paths`."""
        return self.output_paths()

    def appended_paths(self) -> list[Path]:
        """Those of :meth:`planned_paths` written in place (appended to, truncated)
        rather than replaced by a rename: the run refuses also a hard link there.
        Default: :meth:`output_paths`."""
        return self.output_paths()

    def session_timing(self) -> dict:
        """Seconds of this session to add to run.json ``timing`` (default: none)."""
        return {}

    def summary(self) -> list[str]:
        """Lines for the user at the end of a completed run (default: none)."""
        return []


def check_names(writers) -> None:
    """Raise ValueError unless the writers' names are unique (they key the checkpoint)."""
    names = [w.name for w in writers]
    if len(set(names)) != len(names):
        raise ValueError(f"writer names must be unique, got {names}")
