"""The writer framework: :class:`Writer`, the :class:`Snapshot` it is handed, and triggers.

As in HOOMD-blue's ``hoomd.write``: every output of a run is a writer on a trigger of the step number.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

# --------------------------------------------------------------------------- triggers and writers

@dataclass(frozen=True)
class Periodic:
    """Fires at steps ``phase + k * period`` (k = 0, 1, ...), like HOOMD's
    ``hoomd.trigger.Periodic``."""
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


@dataclass
class Snapshot:
    """The state at one step, handed to every writer whose trigger fires there.

    ``state`` is :meth:`Simulation.state` (NumPy arrays, (R, N, ...));
    ``time`` is the simulated time (``t = t_origin + (step - step_origin) dt``,
    from integer steps, so a resumed run records the same values).
    ``state["neighbour_count"]`` is |L_i| at the start of the step that led
    here (for the first record: of the initial state itself).
    """
    step: int
    time: float
    state: dict
    cfg: object
    sim: object
    cache: dict = field(default_factory=dict)


class Writer:
    """Base class of everything a run writes on a trigger.

    Subclasses set ``name`` (the checkpoint stores ``records_<name>``),
    ``trigger`` (a :class:`Periodic`) and ``file_patterns`` (globs relative to
    the run folder that ``--force`` removes), and implement:

    - ``open(ctx, resume_count)``: ``resume_count`` None starts new files;
      an int means "continue: keep exactly that many records" (truncate the
      rest) or raise :class:`RunError` if fewer exist;
    - ``write(snap)``: write one record for :class:`Snapshot` ``snap`` and
      increment ``count``;
    - ``flush()`` and ``close(meta)``: ``meta`` is the final run.json dict;
    - optionally ``checkpoint_state() -> dict[str, ndarray]`` and
      ``restore_state(state)``: a writer that accumulates (the online MSD
      correlator, the density map) returns its whole state with the record
      count; the checkpoint stores it as ``state_<name>__<key>``, and a
      resume hands it back to ``restore_state`` before ``open`` (an empty
      dict when the checkpoint holds none).

    ``ctx`` has ``cfg``, ``folder``, ``sim`` and ``meta`` (run.json as a dict).
    A trigger other than :class:`Periodic` needs ``__call__(step) -> bool`` and
    ``next_after(step) -> int`` (a Periodic with phase 0 is moved to the run's
    first step).
    ``seconds`` accumulates the wall time spent in ``write`` (reported in
    run.json ``timing.writers_s``). A movie writer, for example::

        class MovieFrames(Writer):
            name, file_patterns = "movie", ["movie*.mp4", "latest.png"]
            def __init__(self, cfg, folder):
                super().__init__(Periodic(cfg.render_stride))
                ...
            def open(self, ctx, resume_count):   # a movie cannot be truncated:
                ...                             # on resume start the next part
            def write(self, snap):
                ...                             # render snap.state, append the frame
                self.count += 1

        WRITER_FACTORIES.append(
            lambda cfg, folder: MovieFrames(cfg, folder) if cfg.render_stride else None)
    """
    name = "writer"
    file_patterns: list[str] = []

    def __init__(self, trigger: Periodic):
        self.trigger = trigger
        self.count = 0
        self.seconds = 0.0

    def open(self, ctx, resume_count: int | None) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def write(self, snap: Snapshot) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def flush(self) -> None:
        pass

    def close(self, meta: dict | None = None) -> None:
        pass

    def files(self, folder: Path) -> list[Path]:
        """The files of this writer that exist in ``folder``."""
        out = []
        for pattern in self.file_patterns:
            out.extend(sorted(Path(folder).glob(pattern)))
        return out
