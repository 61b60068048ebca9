"""The run loop behind ``taichi-school run``: one config, one folder, nothing lost.

Writers on triggers (as in HOOMD-blue): every output is a :class:`~taichi_school.writers.base.Writer`
with a trigger on the step number; the loop knows them only through that interface (the list comes
from :func:`~taichi_school.writers.defaults.default_writers` or ``run(writers=...)``). The loop
advances the simulation by whole chunks to the next step at which some trigger fires (or the end,
or after about :data:`CHUNK_TARGET_S` seconds of stepping, so that signals and wall-clock
checkpoints are served promptly), then calls the writers whose trigger fires there.

Order of operations of :meth:`_Run.execute` (as ``hoomd.Simulation.run``):

At the start
    0. The SIGINT/SIGTERM handlers (:mod:`.signals`) are installed, unless the command line
       installed them already, before its imports (then a signal before step 1 stops the
       command at once: nothing written, no folder).
    1. Folder (:mod:`.folder`): from here on a signal is recorded and served by a clean stop
       (see "On a signal"). Create it, take its lock (a second process is refused), decide from
       its run.json: a new run, a resume from ``checkpoint.npz``, "already completed", or a
       refusal (:class:`RunError`, nothing changed); ``--force`` removes the run's own files first.
    2. Simulation: a new one from the config (step ``start``), or, on resume (:mod:`.checkpoint`),
       the checkpoint is checked against the config, every writer gets its stored state
       (``restore_state``) and the simulation continues from the checkpoint's state (a replica
       not finite there is held, as in 9, and recorded in run.json ``failed_replicas``); the
       record count of every writer is read.
    3. Every writer's trigger becomes ``trigger.anchored(start)`` (records at
       ``start + k * stride``, i.e. ``t = 0, every, 2 every, ...``).
    4. run.json (:mod:`.meta`): the base record (new run) or the stored one, status ``running``,
       the writers' ``output_paths()`` and a new session entry.
    5. Every writer is opened (``open(ctx, resume_count)``: new files, or truncated to the
       checkpoint's record counts); if one fails, those opened are closed.
    6. ``config.yaml`` and run.json are written.
The loop
    7. The handlers go to their running phase; the progress bar or log starts.
    8. A fresh start checks the initial state; the writers whose trigger fires at ``start`` get
       it after the first step, before its check (|L_i| of that state is known then; a run
       failing at step 1 keeps it), or at once when there is no step.
    9. Per chunk: step to ``target = min(end, step + cap, every trigger's next_after(step))``
       (one step while a first record waits, also after a signal), sync, get the state and
       check it (finite, speed <= :data:`SPEED_LIMIT` v0; otherwise the run fails); call
       ``write`` of every writer whose trigger fires at ``target``; update the progress; write
       a checkpoint when ``output.checkpoint_every`` wall seconds passed (never at the end: that
       one follows). ``cap`` grows so a chunk takes about :data:`CHUNK_TARGET_S` seconds.
   10. At the end or after a signal: ``flush`` every writer, then a checkpoint
       (``checkpoint_state`` of every writer; :mod:`.checkpoint`).
On a signal
    The first SIGINT or SIGTERM ends the loop after the current chunk (10 follows, status
    ``interrupted``, exit 130 / 143, the command that resumes is printed). A second one stops
    at once, without a new checkpoint (the last one is kept). During the closing (11) signals
    are only reported. One that comes during the start-up (1-6) lets it finish (Taichi's
    compile cannot be cut short) and the loop stop after its first step, so a new run keeps
    its t = 0 record and a resume gives the files of an uninterrupted run. A second one during
    1-2 stops at once (nothing was written yet: the folder a new run created is removed, the
    run being resumed is left as it was), one during 3-6 as soon as the loop starts.
At the end (always, also after a failure)
   11. The progress closes; run.json gets the status (``completed``, ``interrupted`` or
       ``failed`` with ``reason``), ``close(meta)`` of every opened writer, run.json is
       written; the signal handlers are restored.
   12. A completed run prints the writers' ``summary()`` and the folder's files.

``--resume`` truncates every file to the record counts stored in the checkpoint (records
written after it by a run killed with SIGKILL are dropped, never duplicated); the files of a
resumed run equal those of an uninterrupted one (bit for bit on the CPU in float64). Without a
checkpoint it starts again from t = 0.
"""
from __future__ import annotations

import shlex
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from ..errors import OutputError, RunError
from ..files import display_path
from ..runfolder import CHECKPOINT, CONFIG_YAML, RUN_JSON, write_config_yaml, write_json_atomic
from ..writers.base import RunContext, Snapshot, check_names
from ..writers.defaults import default_writers
from .checkpoint import load_checkpoint, save_checkpoint
from .folder import FolderLock, remove_if_empty, default_run_folder, open_folder, plan_run
from .meta import base_meta, begin_session, final_summary, session_timing, update_meta
from .progress import Progress
from .sanity import SPEED_LIMIT, Blowup, check_replicas, check_state
from .result import EXIT_COMPLETED, EXIT_FAILED, EXIT_SIGINT, EXIT_SIGTERM, EXIT_USAGE, RunResult
from .signals import CLOSING, OPENING, RUNNING, STARTING, HardStop, StopSignals, signal_name

__all__ = ["run", "RunResult", "check_state", "SPEED_LIMIT", "CHUNK_TARGET_S", "EXIT_COMPLETED",
           "EXIT_FAILED", "EXIT_USAGE", "EXIT_SIGINT", "EXIT_SIGTERM"]

#: Longest stretch of stepping between two looks at signals and the wall clock.
CHUNK_TARGET_S = 0.25

class _Run:
    """One invocation of a run in a folder; :meth:`execute` does it (see the module)."""

    def __init__(self, cfg, folder: Path, *, resume: bool, force: bool, writers, progress: str,
                 resume_command: str | None, command: list[str] | None, signals=None):
        self.cfg, self.folder = cfg, Path(folder)
        self.resume, self.force = resume, force
        self.writers = list(writers)
        check_names(self.writers)
        self.progress_mode = progress
        self.resume_command = resume_command or (
            f"taichi-school run {shlex.quote(display_path(self.folder))} --resume")
        self.command = command
        self.dt = float(cfg.integrator.dt)
        self.agents = int(cfg.model.N) * int(cfg.n_replicas)
        self.sim = None
        self.lock = FolderLock(self.folder)
        self.signals = signals if signals is not None else StopSignals()
        self.progress = None
        self.opened = []
        self.meta: dict = {}
        self.session: dict = {}
        self.timing = {"stepping_s": 0.0, "checking_s": 0.0, "checkpoint_s": 0.0}
        self.last_checkpoint = None  # its run.json entry
        self.start_step = 0
        self.end_step = 0
        self.created_folders: list[Path] = []  # by open_folder: removed again if the start fails
        self.extending = False  # a completed run continued to a later end
        self._wall0 = 0.0  # perf_counter() at the session's start
        self._last_ckpt_wall = 0.0  # monotonic() at the last checkpoint
        self._good_step = 0  # the last step whose state passed the checks

    # ------------------------------------------------------------ helpers
    def log(self, msg: str) -> None:
        line = f"taichi-school: {msg}"
        if self.progress is not None:
            self.progress.write(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def time_of(self, step: int) -> float:
        """Simulated time at ``step``, from integer steps (see Simulation.time_at)."""
        return float(self.sim.time_at(step))

    def _relative(self, p: Path) -> str:
        return str(Path(p).relative_to(self.folder)) if Path(p).is_relative_to(self.folder) else str(p)

    # ------------------------------------------------------------ start (1, 2)
    def prepare(self):
        """1: create the folder, take its lock and decide (see :func:`plan_run`). Returns
        the checkpoint to resume from, None (start at t = 0) or "completed"."""
        self.signals.enter(STARTING)  # from here on a signal is served by a clean stop
        self.created_folders = open_folder(self.folder)
        self.lock.acquire()
        plan, prior = plan_run(self.folder, self.cfg, self.writers, resume=self.resume,
                               force=self.force)
        if prior is not None:
            self.meta = prior
        self.extending = prior is not None and prior.get("status") == "completed"
        return plan

    def _start_simulation(self, plan) -> dict | None:
        """2: the simulation, new or from the checkpoint; the record counts on resume."""
        from ..engine.simulation import Simulation
        try:
            if isinstance(plan, Path):
                resume = load_checkpoint(plan, self.cfg, self.writers)
                self.sim, self.start_step, self.end_step = resume.sim, resume.start_step, resume.end_step
                self.last_checkpoint = resume.entry
                if resume.held:  # not finite in the checkpoint: held, noted in the run's run.json
                    self._hold(resume.held, self.cfg.n_replicas - int(self.sim.state()["held"].sum()))
                return resume.counts
            self.sim = Simulation(self.cfg)
            self.start_step = self.sim.step_count
            self.end_step = self.start_step + int(self.cfg.integrator.n_steps)
            return None
        except RunError:
            raise
        except (ValueError, RuntimeError, OSError) as exc:
            raise RunError(f"cannot start the run: {exc}") from None

    # ------------------------------------------------------------ run.json and checkpoints
    def _update_meta(self, status: str | None = None, reason: str | None = None) -> None:
        step = self.sim.step_count
        update_meta(self.meta, self.session, step=step, t=self.time_of(step),
                    start_step=self.start_step, end_step=self.end_step,
                    t_end=self.time_of(self.end_step),
                    records={w.name: w.count for w in self.writers},
                    checkpoint=self.last_checkpoint,
                    wall_time_s=time.perf_counter() - self._wall0,
                    timing=session_timing(self.timing, self.writers), agents=self.agents,
                    status=status, reason=reason)

    def _write_meta(self) -> None:
        write_json_atomic(self.folder / RUN_JSON, self.meta)

    def checkpoint(self) -> None:
        t0 = time.perf_counter()
        self.last_checkpoint = save_checkpoint(self.folder, self.sim, self.writers,
                                               self.start_step, self.end_step)
        self._last_ckpt_wall = time.monotonic()
        self.timing["checkpoint_s"] += time.perf_counter() - t0
        self._update_meta()
        self._write_meta()

    # ------------------------------------------------------------ main
    def execute(self) -> RunResult:
        where = display_path(self.folder)
        self.opened = []
        self.signals.install(self.log)
        try:
            plan = self.prepare()                                       # 1
            if plan == "completed":
                return RunResult("completed", EXIT_COMPLETED, self.folder,
                                 f"the run in {where} is already completed; nothing to resume")
            fresh_meta = not self.meta
            counts = self._start_simulation(plan)                       # 2
            self.signals.enter(OPENING)
            for w in self.writers:                                      # 3
                w.trigger = w.trigger.anchored(self.start_step)
            if fresh_meta:                                              # 4
                self.meta = base_meta(self.cfg, self.folder, self.resume_command)
            files = {"run": RUN_JSON, "config": CONFIG_YAML, "checkpoint": CHECKPOINT,
                     **{w.name: [self._relative(p) for p in w.output_paths()] for w in self.writers}}
            self._wall0 = time.perf_counter()
            self.session = begin_session(self.meta, self.cfg, resume_command=self.resume_command,
                                         files=files, resumed=counts is not None or not fresh_meta,
                                         step=self.sim.step_count, command=self.command)
            self._update_meta("running")
            ctx = RunContext(self.cfg, self.folder, self.sim, self.meta)
            try:                                                        # 5
                for w in self.writers:  # every check that can refuse, before any byte is written
                    w.prepare(ctx, None if counts is None else counts[w.name])
                for w in self.writers:
                    w.open(ctx, None if counts is None else counts[w.name])
                    self.opened.append(w)
            except BaseException:
                self.meta["sessions"].pop()
                self._close_writers(None)
                raise
            write_config_yaml(self.folder, self.cfg)                    # 6
            self._write_meta()
            return self._run_loop(fresh_start=counts is None)
        finally:
            self.lock.release()
            self.signals.restore()

    def _close_writers(self, meta) -> None:
        opened, self.opened = self.opened, []
        for w in opened:
            try:
                w.close(meta)
            except Exception as exc:  # noqa: BLE001
                self.log(f"closing the {w.name} writer failed: {exc}")

    def _fire(self, snap: Snapshot) -> None:
        for w in self.writers:
            if w.trigger(snap.step):
                w.write(snap)

    def _state(self) -> dict:
        t0 = time.perf_counter()
        st = self.sim.state()
        self.timing["state_transfer_s"] = self.timing.get("state_transfer_s", 0.0) + time.perf_counter() - t0
        return st

    def _check(self, state: dict, step: int) -> dict:
        """Check ``state`` (:func:`check_replicas`). A replica that fails while others of
        the batch go on is recorded in run.json ``failed_replicas`` and held
        (``Simulation.hold_replicas``); when none is left the run fails
        (:class:`Blowup`). Returns the state to record (fresh after a hold)."""
        t0 = time.perf_counter()
        bad = check_replicas(state, float(self.cfg.model.v0))
        self.timing["checking_s"] += time.perf_counter() - t0
        if not bad:
            self._good_step = step
            return state
        t, good = self.time_of(step), self.time_of(self._good_step)
        held = set(np.flatnonzero(state["held"])) if "held" in state else set()
        left = [r for r in range(self.cfg.n_replicas) if r not in held and r not in {b[0] for b in bad}]
        if not left:
            r, i, what = bad[0]
            ck = self.last_checkpoint
            kept = (f"the last good checkpoint (t = {ck['t']:.6g}) is kept" if ck
                    else "there is no checkpoint")
            more = f"; {len(bad) - 1} other replica(s) failed with it" if len(bad) > 1 else ""
            raise Blowup(f"replica {r}, agent {i}, t = {t:.6g}: {what} (the state was good at "
                         f"t = {good:.6g}; {kept}){more}")
        self._hold({r: f"agent {i}, t = {t:.6g}: {what} (the state was good at t = {good:.6g})"
                    for r, i, what in bad}, len(left))
        self.sim.hold_replicas([b[0] for b in bad])
        self._good_step = step
        return self._state()

    def _hold(self, reasons: dict, left: int) -> None:
        """Record replicas held from here on ({index: why}) in run.json and say so."""
        for r, why in reasons.items():
            self.meta.setdefault("failed_replicas", {})[str(r)] = why
            self.log(f"replica {r} failed: {why}; it is held from here on (its observables are NaN), "
                     f"the other {left} go on")

    def _run_loop(self, fresh_start: bool) -> RunResult:
        """7-12: step to the end or a stop, then record the outcome however the loop ended."""
        sim, cfg = self.sim, self.cfg
        sim.check_steps = False  # step(check=False): self._check below checks, speed included
        status, reason, exit_code = "running", None, EXIT_COMPLETED
        self._good_step = sim.step_count
        self._last_ckpt_wall = time.monotonic()
        try:
            try:
                self.signals.enter(RUNNING)                             # 7
                self.progress = Progress(self, self.progress_mode)
                verb = "running" if fresh_start else ("extending" if self.extending else "resuming")
                self.log(f"{verb} {cfg.name} ({cfg.model.N} agents x {cfg.n_replicas} replica"
                         f"{'s' if cfg.n_replicas != 1 else ''}, t = {self.time_of(sim.step_count):.6g}"
                         f" -> {self.time_of(self.end_step):.6g}) in {display_path(self.folder)}")
                pending = self._first_record() if fresh_start else None  # 8
                step = self._step_to_end(pending)                        # 9
                status, reason, exit_code = self._stop_outcome(step)     # 10
                for w in self.opened:
                    w.flush()
                self.checkpoint()
            except Blowup as exc:
                status, reason, exit_code = "failed", str(exc), EXIT_FAILED
            except HardStop as exc:
                status, exit_code = "interrupted", 128 + int(exc.signum)
                ck = self.last_checkpoint
                reason = (f"second {signal_name(exc.signum)}: stopped at once without a new "
                          "checkpoint; a resume continues from "
                          + (f"t = {ck['t']:.6g}" if ck else "t = 0"))
            except KeyboardInterrupt:
                status, exit_code = "interrupted", EXIT_SIGINT
                reason = "KeyboardInterrupt: stopped without a new checkpoint"
            except OutputError as exc:  # a full disk is the machine's state, not a bug: no traceback
                status, reason, exit_code = "failed", str(exc), EXIT_FAILED
            except Exception as exc:  # noqa: BLE001 - recorded, then reported as one line
                status, exit_code = "failed", EXIT_FAILED
                reason = f"{type(exc).__name__}: {exc}"
                self.meta["traceback"] = traceback.format_exc()
        finally:                                                         # 11
            status, reason, exit_code = self._close(status, reason, exit_code)
        return self._result(status, reason, exit_code)                   # 12

    def _first_record(self) -> Snapshot | None:
        """8: check the initial state; its record waits for the first step (returned) or is written."""
        sim, step = self.sim, self.sim.step_count
        st = self._check(self._state(), step)
        if not any(w.trigger(step) for w in self.writers):
            return None
        snap = Snapshot(step, self.time_of(step), st, self.cfg, sim)
        if step < self.end_step:
            return snap  # |L_i| of this state is known after the first step
        snap.state["neighbour_count"] = sim.neighbour_lists()[1]
        self._fire(snap)
        return None

    def _step_to_end(self, pending: Snapshot | None) -> int:
        """9: step chunk by chunk to the end or a stop (``pending`` gets its step); the step reached."""
        import taichi as ti
        sim, end = self.sim, self.end_step
        ckpt_every = float(self.cfg.output.checkpoint_every)
        step, cap = sim.step_count, 1
        while step < end and (self.signals.stop_signal is None or pending is not None):
            target = min([end, step + cap] + [w.trigger.next_after(step) for w in self.writers])
            if pending is not None:
                target = step + 1
            t0 = time.perf_counter()
            sim.step(target - step)
            ti.sync()
            elapsed = time.perf_counter() - t0
            self.timing["stepping_s"] += elapsed
            per_step = elapsed / (target - step)
            step = target
            grow = max(4 * cap, 4)
            cap = int(min(max(1.0, CHUNK_TARGET_S / per_step), grow)) if per_step > 0 else grow
            st = self._state()
            if pending is not None:  # before the check: the start's record stays if this step fails
                pending.state["neighbour_count"] = st["neighbour_count"]
                self._fire(pending)
                pending = None
            st = self._check(st, step)
            self._fire(Snapshot(step, self.time_of(step), st, self.cfg, sim))
            self.progress.update(step)
            if time.monotonic() - self._last_ckpt_wall >= ckpt_every and step < end:
                self.checkpoint()
        return step

    def _stop_outcome(self, step: int) -> tuple[str, str | None, int]:
        """10: (status, reason, exit code) of a loop that stopped at ``step``."""
        if step >= self.end_step:
            return "completed", None, EXIT_COMPLETED
        signum = self.signals.stop_signal
        during = " during the start-up, stopped" if self.signals.stop_phase != RUNNING else ""
        when = f"{signal_name(signum)}{during} at t = {self.time_of(step):.6g}"
        return "interrupted", when, 128 + int(signum)

    def _close(self, status: str, reason: str | None, exit_code: int) -> tuple[str, str | None, int]:
        """11: close the progress and writers, write the outcome (still "running": failed) to run.json."""
        self.signals.enter(CLOSING)
        try:
            if self.progress is not None:
                self.progress.close()
            self.progress = None
            if status == "running":
                status, reason, exit_code = "failed", "unexpected stop", EXIT_FAILED
            self._update_meta(status, reason)
            self._close_writers(self.meta)
            try:
                self._write_meta()
            except Exception as exc:  # noqa: BLE001
                self.log(f"writing {RUN_JSON} failed: {exc}")
        finally:
            self.signals.restore()
        return status, reason, exit_code

    def stopped_at_start(self, signum: int) -> RunResult:
        """The result of a second signal during the start-up (before any file was written)."""
        what = f"second {signal_name(signum)} during the start-up: stopped at once"
        if self.meta:  # a run already in the folder: left as it was
            msg = (f"interrupted ({what}; {display_path(self.folder)} is as it was); resume "
                   f"with:\n    {self.resume_command}")
        else:
            again = f"; start it again with:\n    {shlex.join(self.command)}" if self.command else ""
            msg = f"interrupted ({what}, nothing was written){again}"
        return RunResult("interrupted", 128 + int(signum), self.folder, msg)

    def _result(self, status: str, reason: str | None, exit_code: int) -> RunResult:
        where = display_path(self.folder)
        if status == "completed":
            m = self.meta
            rate = m.get("agent_steps_per_s")
            msg = (f"completed {self.cfg.name} in {where} (t = {m['t']:.6g}, "
                   f"{m['wall_time_s']:.1f} s" + (f", {rate:.3g} agent-steps/s" if rate else "") + ")"
                   + "".join(f"\n    {line}" for line in final_summary(self.folder, self.writers))
                   + "".join(f"\n    replica {r} failed: {why}"
                             for r, why in sorted((m.get("failed_replicas") or {}).items(),
                                                  key=lambda kv: int(kv[0]))))
        elif status == "interrupted":
            msg = f"interrupted ({reason}); resume with:\n    {self.resume_command}"
        else:
            msg = f"run failed: {reason}; see {display_path(self.folder / RUN_JSON)}"
        return RunResult(status, exit_code, self.folder, msg)


def run(cfg, out=None, *, resume: bool = False, force: bool = False, writers=None,
        progress: str = "auto", resume_command: str | None = None,
        command: list[str] | None = None, log_result: bool = True, signals=None) -> RunResult:
    """Run a config into a run folder (the order of operations: see the module).

    Parameters
    ----------
    cfg : taichi_school.config.RunConfig
        The run.
    out : str or pathlib.Path, optional
        The run folder (default :func:`default_run_folder`).
    resume : bool, optional
        Continue the run in ``out`` from its checkpoint.
    force : bool, optional
        Remove a previous run's files first.
    writers : list of taichi_school.writers.base.Writer, optional
        What the run writes (default :func:`default_writers`; e.g.
        ``default_writers(cfg, out) + [mine]``).
    progress : {"auto", "bar", "log", "none"}, optional
        "auto": a tqdm bar when stderr is a terminal, else log lines.
    resume_command : str, optional
        The command printed on interruption (default ``taichi-school run <folder> --resume``).
    command : list of str, optional
        The command line that started the run, recorded in run.json and printed to start
        it again after a stop during the start-up.
    log_result : bool, optional
        Print the result's message on stderr.
    signals : taichi_school.run.signals.StopSignals, optional
        The signal handlers to use (the command line's, installed before its imports;
        default: new ones, installed when the run starts).

    Returns
    -------
    RunResult

    Raises
    ------
    RunError
        A mistake in how the run was asked for (nothing is changed then).
    """
    if resume and force:
        raise RunError("--resume and --force exclude each other: --resume continues the run in the "
                       "folder, --force starts it over")
    folder = Path(out) if out is not None else default_run_folder(cfg)
    if writers is None:
        writers = default_writers(cfg, folder)
    job = _Run(cfg, folder, resume=resume, force=force, writers=writers, progress=progress,
               resume_command=resume_command, command=command, signals=signals)
    try:
        result = job.execute()
    except RunError:
        if job.created_folders:
            remove_if_empty(folder, job.created_folders)
        raise
    except HardStop as exc:  # a second signal during the start-up: nothing was written yet
        if job.created_folders:
            remove_if_empty(folder, job.created_folders)
        result = job.stopped_at_start(exc.signum)
    if log_result and result.message:
        print(f"taichi-school: {result.message}", file=sys.stderr, flush=True)
    return result
