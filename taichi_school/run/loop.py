"""The run loop behind ``taichi-school run``: one config, one folder, nothing lost.

A run advances a :class:`~taichi_school.simulation.Simulation` from its
config to ``integrator.t_end`` and records what it made in one folder
(default ``renders/<name>-<hash8>/`` relative to the current directory,
``hash8`` taken over the canonical JSON of the resolved config):

``run.json``
    The resolved config (as a dict and as YAML text), its hash, the replica
    seeds and control parameters, versions (taichi-school, Taichi, NumPy,
    Python), arch, precision, threads, host, start and end times, wall time,
    agent-steps per second, the time spent stepping and in each writer, and
    ``status``: ``running``, ``completed``, ``interrupted`` or ``failed``
    (with ``reason``). Written atomically at the start, at every checkpoint,
    and at the end, interruption or failure. ``sessions`` lists every
    invocation (the first one and each ``--resume``).
``config.yaml``
    The resolved config (the same as run.json's ``config_yaml``).
``observables.h5``
    :class:`ObservablesWriter`: the measurements of
    :func:`taichi_school.observables.observe` every ``output.observe_every``.
``trajectory.gsd`` (one replica) or ``trajectory-r000.gsd``, ``trajectory-r001.gsd``, ... (R > 1)
    :class:`TrajectoryWriter`: HOOMD-schema frames every ``output.trajectory_every``.
``analysis.h5`` (only when the config's ``analysis`` section switches a measurement on)
    :class:`taichi_school.analysis.online.OnlineAnalysisWriter`: the online MSD
    correlator, density map and swirl weight.
``checkpoint.npz``
    :meth:`Simulation.save_state` plus the number of records every writer had
    written (``records_<writer name>``), written atomically every
    ``output.checkpoint_every`` wall-clock seconds, at the end and on
    interruption; never over a state that failed the sanity check.

Writers on triggers (as in HOOMD-blue): every output is a :class:`Writer`
with a :class:`Periodic` trigger on the step number. The loop advances the
simulation by whole chunks to the next step at which some trigger fires (or
the end, or after about :data:`CHUNK_TARGET_S` seconds of stepping, so that
signals and wall-clock checkpoints are served promptly), then calls the
writers whose trigger fires there. Records are written at steps
``start + k * stride`` (``t = 0, observe_every, 2 observe_every, ...``),
the first one at the start. The movie writer (issue 5) plugs in here: append
a factory ``f(cfg, folder) -> Writer | None`` to :data:`WRITER_FACTORIES`, or
pass ``writers=`` to :func:`run`.

Interruption: the first SIGINT or SIGTERM lets the current chunk finish,
then writes the due records, a checkpoint, flushes and closes every file,
sets status ``interrupted``, prints the command that resumes the run and
exits with 130 (SIGINT) or 143 (SIGTERM). A second signal stops at once
(the last checkpoint is kept). ``--resume`` loads the checkpoint, truncates
every file to the record counts stored in it (records written after it by a
run killed with SIGKILL are dropped, never duplicated) and continues; the
files of a resumed run equal those of an uninterrupted one (bit for bit on
the CPU in float64). Without a checkpoint it starts again from t = 0.

Sanity check: after every chunk the state must be finite with every speed
<= :data:`SPEED_LIMIT` v0; otherwise the run stops, naming replica, agent
and time, with status ``failed``, exit code 1, and the last good checkpoint
kept.
"""
from __future__ import annotations

import os
import platform
import shlex
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import RunError
from ..files import display_path
from ..writers.base import Periodic, Snapshot
from ..writers.defaults import default_writers
from ..writers.observables_h5 import ObservablesWriter
from .checkpoint import CHECKPOINT
from .folder import _Lock, _remove_if_empty, default_run_folder
from .meta import (
    CONFIG_YAML,
    RUN_FORMAT,
    RUN_JSON,
    _now,
    _write_text_atomic,
    final_summary,
    read_run_json,
    write_json_atomic,
)
from .progress import _Progress

#: A speed above SPEED_LIMIT * v0 is far beyond any the model reaches: the run stops.
SPEED_LIMIT = 100.0
#: Longest stretch of stepping between two looks at signals and the wall clock.
CHUNK_TARGET_S = 0.25

EXIT_COMPLETED = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_SIGINT = 128 + signal.SIGINT    # 130
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143
#: Files of a run that ``--force`` removes (besides each writer's own file patterns).
RUN_FILE_PATTERNS = [RUN_JSON, CONFIG_YAML, CHECKPOINT, ".checkpoint-*.npz", "*.tmp"]


@dataclass
class RunResult:
    """What :func:`run` did: ``status`` (completed, interrupted, failed), the
    process ``exit_code`` (0, 130/143, 1), the run ``folder`` and a ``message``."""
    status: str
    exit_code: int
    folder: Path
    message: str = ""




# --------------------------------------------------------------------------- the run

class _HardStop(BaseException):
    """A second SIGINT/SIGTERM: stop at once."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


class _Blowup(Exception):
    def __init__(self, message):
        super().__init__(message)


@dataclass
class _Context:
    cfg: object
    folder: Path
    sim: object
    meta: dict


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def check_state(state: dict, v0: float, limit: float = SPEED_LIMIT):
    """None if every replica's state is finite with speeds <= ``limit * v0``,
    else ``(replica, agent, description)`` of the first offending agent."""
    v = state["velocities"]
    bad_v = ~np.all(np.isfinite(v), axis=-1)
    bad_x = ~np.all(np.isfinite(state["wrapped_positions"]), axis=-1)
    bad_a = ~(np.isfinite(state["attraction"]) & np.isfinite(state["timer"]))
    bad = bad_v | bad_x | bad_a
    if np.any(bad):
        r, i = (int(k) for k in np.argwhere(bad)[0])
        if bad_v[r, i]:
            what = f"velocity {tuple(float(x) for x in v[r, i])} is not finite"
        elif bad_x[r, i]:
            what = f"position {tuple(float(x) for x in state['wrapped_positions'][r, i])} is not finite"
        else:
            what = (f"attraction {float(state['attraction'][r, i])} / timer "
                    f"{float(state['timer'][r, i])} is not finite")
        return r, i, what
    speed = np.sqrt(np.sum(np.asarray(v, dtype=np.float64) ** 2, axis=-1))
    fast = speed > limit * v0
    if np.any(fast):
        r, i = (int(k) for k in np.argwhere(fast)[0])
        return r, i, f"speed {float(speed[r, i]):.6g} exceeds {limit:g} v0 = {limit * v0:g}"
    return None


class _Run:
    def __init__(self, cfg, folder: Path, *, resume: bool, force: bool, writers, progress: str,
                 resume_command: str | None, command: list[str] | None):
        self.cfg = cfg
        self.folder = Path(folder)
        self.resume = resume
        self.force = force
        self.writers = writers
        self.progress_mode = progress
        self.resume_command = resume_command or (
            f"taichi-school run {shlex.quote(display_path(self.folder))} --resume")
        self.command = command
        self.dt = float(cfg.integrator.dt)
        self.agents = int(cfg.model.N) * int(cfg.n_replicas)
        self.sim = None
        self.lock = _Lock(self.folder)
        self.stop_signal = None
        self._closing = False
        self._old_handlers = {}
        self.progress = None
        self.meta: dict = {}
        self.session: dict = {}
        self.timing = {"stepping_s": 0.0, "checking_s": 0.0, "checkpoint_s": 0.0}
        self.last_checkpoint = None  # dict describing it
        self.start_step = 0
        self.end_step = 0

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

    # ------------------------------------------------------------ folder decisions
    def prepare(self):
        """Check the folder and take its lock. Returns the checkpoint to resume from, None
        (start at t = 0) or "completed" (a --resume of a finished run)."""
        folder = self.folder
        where = display_path(folder)
        if folder.exists() and not folder.is_dir():
            raise RunError(f"{where} exists and is not a folder")
        created = not folder.exists()
        folder.mkdir(parents=True, exist_ok=True)
        self._created_folder = created
        self.lock.acquire()
        prior = read_run_json(folder) if not self.force else None
        ours = [p for w in self.writers for p in w.files(folder)] + \
            [folder / n for n in (RUN_JSON, CHECKPOINT) if (folder / n).exists()]
        if self.force:
            self._remove_outputs()
            return None
        if prior is None:
            if self.resume:
                raise RunError(f"nothing to resume in {where} (no run.json); run without --resume "
                               "to start the run")
            if ours:
                raise RunError(f"{where} holds output files ({', '.join(p.name for p in ours)}) but no "
                               "run.json; use --force to overwrite them or --out to choose another folder")
            return None
        status = prior.get("status", "unknown")
        if prior.get("hash") != self.cfg.hash8():
            raise RunError(f"{where} holds a run of another config (hash {prior.get('hash')}, this "
                           f"config {self.cfg.hash8()}); use --force to overwrite it or --out to "
                           "choose another folder")
        if not self.resume:
            if status == "completed":
                raise RunError(f"a completed run of this config is already in {where}; use --force "
                               "to run it again or --out to choose another folder")
            raise RunError(f"an unfinished run of this config (status {status}, t = "
                           f"{prior.get('t', '?')}) is in {where}; use --resume to continue it or "
                           "--force to start over")
        if status == "completed":
            return "completed"
        self.meta = prior
        ckpt = folder / CHECKPOINT
        return ckpt if ckpt.is_file() else None

    def _remove_outputs(self) -> None:
        paths = set()
        for pattern in RUN_FILE_PATTERNS:
            paths.update(self.folder.glob(pattern))
        for w in self.writers:
            paths.update(w.files(self.folder))
        for p in sorted(paths):
            if p.is_file():
                p.unlink()

    # ------------------------------------------------------------ metadata
    def _base_meta(self) -> dict:
        cfg = self.cfg
        from ..engine import backend
        params = cfg.replica_parameters()
        b = cfg.backend
        return {
            "format": RUN_FORMAT,
            "name": cfg.name,
            "hash": cfg.hash8(),
            "folder": str(self.folder.absolute()),
            "status": "running",
            "reason": None,
            "config": cfg.to_dict(),
            "config_yaml": cfg.to_yaml(),
            "seeds": cfg.replica_seeds(),
            "replica_parameters": {k: np.asarray(v).tolist() for k, v in params.items()},
            "n_agents": int(cfg.model.N),
            "n_replicas": int(cfg.n_replicas),
            "dt": self.dt,
            "versions": backend.versions(),
            "arch": b.arch,
            "precision": b.precision,
            "threads": b.threads,
            "cpu_count": os.cpu_count(),
            "host": platform.node(),
            "platform": platform.platform(),
            "started": _now(),
            "ended": None,
            "wall_time_s": 0.0,
            "agent_steps": 0,
            "agent_steps_per_s": None,
            "files": {},
            "records": {},
            "checkpoint": None,
            "timing": {},
            "sessions": [],
            "resume_command": self.resume_command,
        }

    def _update_meta(self, status: str | None = None, reason: str | None = None) -> None:
        m, s = self.meta, self.session
        step = self.sim.step_count
        s["end_step"] = step
        s["wall_time_s"] = time.perf_counter() - self._wall0
        s["timing"] = self._timing()
        if status is not None:
            s["status"] = status
            m["status"] = status
            m["reason"] = reason
            if status != "running":
                s["ended"] = m["ended"] = _now()
        m["step"] = step
        m["t"] = self.time_of(step)
        m["start_step"] = self.start_step
        m["end_step"] = self.end_step
        m["t_end"] = self.time_of(self.end_step)
        m["records"] = {w.name: w.count for w in self.writers}
        m["checkpoint"] = self.last_checkpoint
        sessions = m["sessions"]
        wall = sum(float(x.get("wall_time_s") or 0.0) for x in sessions)
        steps = sum(max(0, int(x.get("end_step", x["start_step"])) - int(x["start_step"]))
                    for x in sessions)
        m["wall_time_s"] = wall
        m["agent_steps"] = steps * self.agents
        m["agent_steps_per_s"] = steps * self.agents / wall if wall > 0 else None
        total: dict = {}
        for x in sessions:
            for key, value in (x.get("timing") or {}).items():
                if isinstance(value, dict):
                    sub = total.setdefault(key, {})
                    for k2, v2 in value.items():
                        sub[k2] = sub.get(k2, 0.0) + v2
                else:
                    total[key] = total.get(key, 0.0) + value
        stepping = total.get("stepping_s", 0.0)
        if stepping > 0:
            total["agent_steps_per_s_stepping"] = steps * self.agents / stepping
            total["observe_over_stepping"] = total.get("observing_s", 0.0) / stepping
        m["timing"] = total

    def _timing(self) -> dict:
        t = dict(self.timing)
        t["writers_s"] = {w.name: w.seconds for w in self.writers}
        obs = [w for w in self.writers if isinstance(w, ObservablesWriter)]
        t["observing_s"] = sum(w.observe_seconds for w in obs)
        return t

    def _write_meta(self) -> None:
        write_json_atomic(self.folder / RUN_JSON, self.meta)

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self) -> None:
        t0 = time.perf_counter()
        sim = self.sim
        payload = {}
        payload["run_format"] = np.array(RUN_FORMAT)
        payload["run_start_step"] = np.array(self.start_step, dtype=np.int64)
        payload["run_end_step"] = np.array(self.end_step, dtype=np.int64)
        for w in self.writers:
            payload[f"records_{w.name}"] = np.array(w.count, dtype=np.int64)
            if hasattr(w, "checkpoint_state"):  # accumulator state that must survive a resume
                for key, value in w.checkpoint_state().items():
                    payload[f"state_{w.name}__{key}"] = np.asarray(value)
        sim.save_state(self.folder / CHECKPOINT, extra=payload)
        step = sim.step_count
        self.last_checkpoint = {"file": CHECKPOINT, "step": step, "t": self.time_of(step),
                                "written": _now(),
                                "records": {w.name: w.count for w in self.writers}}
        self._last_ckpt_wall = time.monotonic()
        self.timing["checkpoint_s"] += time.perf_counter() - t0
        self._update_meta()
        self._write_meta()

    def _load_checkpoint(self, path: Path) -> dict:
        from ..engine.simulation import Simulation
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except Exception as exc:  # noqa: BLE001
            raise RunError(f"cannot resume: {path} cannot be read ({exc}); use --force to start "
                           "over") from None
        stored = str(data.get("config", ""))
        if stored and stored != self.cfg.canonical_json():
            raise RunError(f"cannot resume: {path} was written for another config; use --force to "
                           "start over")
        counts = {}
        for w in self.writers:
            key = f"records_{w.name}"
            if key not in data:
                raise RunError(f"cannot resume: {path} has no record count for writer {w.name!r}; "
                               "use --force to start over")
            counts[w.name] = int(data[key])
        for w in self.writers:
            if hasattr(w, "restore_state"):
                prefix = f"state_{w.name}__"
                w.restore_state({k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)})
        if "run_start_step" not in data or "run_end_step" not in data:
            raise RunError(f"cannot resume: {path} is not a run checkpoint; use --force to start over")
        self.sim = Simulation.from_state(path, self.cfg)
        self.start_step = int(data["run_start_step"])
        self.end_step = int(data["run_end_step"])
        step = self.sim.step_count
        self.last_checkpoint = {"file": CHECKPOINT, "step": step, "t": self.time_of(step),
                                "written": None, "records": counts}
        return counts

    # ------------------------------------------------------------ signals
    def _install_signals(self):
        self._old_handlers = {}
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, frame):
            if self._closing:  # already writing the last files: let that finish
                self.log(f"{_signal_name(signum)} received: already stopping, closing the files")
                return
            if self.stop_signal is None:
                self.stop_signal = signum
                self.log(f"{_signal_name(signum)} received: finishing the current steps, then a "
                         "checkpoint (send it again to stop at once)")
            else:
                raise _HardStop(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old_handlers[sig] = signal.signal(sig, handler)
            except (ValueError, OSError):
                pass

    def _restore_signals(self):
        for sig, old in self._old_handlers.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        self._old_handlers = {}

    # ------------------------------------------------------------ main
    def execute(self) -> RunResult:
        from ..engine.simulation import Simulation
        where = display_path(self.folder)
        self.opened = []
        try:
            plan = self.prepare()
            if plan == "completed":
                return RunResult("completed", EXIT_COMPLETED, self.folder,
                                 f"the run in {where} is already completed; nothing to resume")
            counts = None
            fresh_meta = not self.meta
            try:
                if isinstance(plan, Path):
                    counts = self._load_checkpoint(plan)
                else:
                    self.sim = Simulation(self.cfg)
                    self.start_step = self.sim.step_count
                    self.end_step = self.start_step + int(self.cfg.integrator.n_steps)
            except RunError:
                raise
            except (ValueError, RuntimeError, OSError) as exc:
                raise RunError(f"cannot start the run: {exc}") from None
            for w in self.writers:  # records at start + k * period
                if isinstance(w.trigger, Periodic) and w.trigger.phase == 0:
                    w.trigger = Periodic(w.trigger.period, self.start_step)
            if fresh_meta:
                self.meta = self._base_meta()
            m = self.meta
            m["status"], m["reason"], m["ended"] = "running", None, None
            m["resume_command"] = self.resume_command
            m["files"] = {"run": RUN_JSON, "config": CONFIG_YAML, "checkpoint": CHECKPOINT,
                          **{w.name: [self._relative(p) for p in self._writer_paths(w)]
                             for w in self.writers}}
            m.pop("traceback", None)
            for s in m.get("sessions", []):
                if s.get("status") == "running":
                    s["status"] = "killed"  # that process died without updating run.json
            self._wall0 = time.perf_counter()
            self.session = {"started": _now(), "ended": None, "status": "running",
                            "resumed": counts is not None or not fresh_meta,
                            "start_step": self.sim.step_count, "end_step": self.sim.step_count,
                            "pid": os.getpid(), "host": platform.node(),
                            "command": self.command, "wall_time_s": 0.0}
            m.setdefault("sessions", []).append(self.session)
            self._update_meta("running")
            ctx = _Context(self.cfg, self.folder, self.sim, m)
            try:
                for w in self.writers:
                    w.open(ctx, None if counts is None else counts[w.name])
                    self.opened.append(w)
            except BaseException:
                m["sessions"].pop()
                self._close_writers(None)
                raise
            _write_text_atomic(self.folder / CONFIG_YAML, self.cfg.to_yaml())
            self._write_meta()
            return self._run_loop(fresh_start=counts is None)
        finally:
            self.lock.release()

    def _relative(self, p: Path) -> str:
        try:
            return str(Path(p).relative_to(self.folder))
        except ValueError:
            return str(p)

    @staticmethod
    def _writer_paths(w) -> list[Path]:
        if hasattr(w, "paths"):
            return list(w.paths)
        if hasattr(w, "path"):
            return [w.path]
        return []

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
        self.timing["state_transfer_s"] = self.timing.get("state_transfer_s", 0.0) + \
            time.perf_counter() - t0
        return st

    def _check(self, state: dict, step: int) -> None:
        t0 = time.perf_counter()
        bad = check_state(state, float(self.cfg.model.v0))
        self.timing["checking_s"] += time.perf_counter() - t0
        if bad is not None:
            r, i, what = bad
            t = self.time_of(step)
            good = self.time_of(self._good_step)
            ck = self.last_checkpoint
            kept = (f"the last good checkpoint (t = {ck['t']:.6g}) is kept" if ck
                    else "there is no checkpoint")
            raise _Blowup(f"replica {r}, agent {i}, t = {t:.6g}: {what} (the state was good at "
                          f"t = {good:.6g}; {kept})")
        self._good_step = step

    def _run_loop(self, fresh_start: bool) -> RunResult:
        import taichi as ti
        sim, cfg = self.sim, self.cfg
        status, reason, exit_code = "running", None, EXIT_COMPLETED
        self._good_step = sim.step_count
        self._last_ckpt_wall = time.monotonic()
        ckpt_every = float(cfg.output.checkpoint_every)
        self._install_signals()
        try:
            try:
                if self.progress_mode == "auto":
                    mode = "bar" if sys.stderr.isatty() else "log"
                else:
                    mode = self.progress_mode
                self.progress = _Progress(self, mode)
                verb = "running" if fresh_start else "resuming"
                self.log(f"{verb} {cfg.name} ({cfg.model.N} agents x {cfg.n_replicas} replica"
                         f"{'s' if cfg.n_replicas != 1 else ''}, t = {self.time_of(sim.step_count):.6g}"
                         f" -> {self.time_of(self.end_step):.6g}) in {display_path(self.folder)}")
                step = sim.step_count
                end = self.end_step
                pending = None
                if fresh_start:
                    st = self._state()
                    self._check(st, step)
                    if any(w.trigger(step) for w in self.writers):
                        snap = Snapshot(step, self.time_of(step), st, cfg, sim)
                        if step < end:
                            pending = snap  # |L_i| of this state is known after the first step
                        else:
                            snap.state["neighbour_count"] = sim.neighbour_lists()[1]
                            self._fire(snap)
                cap = 1
                while step < end and self.stop_signal is None:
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
                    self._check(st, step)
                    if pending is not None:
                        pending.state["neighbour_count"] = st["neighbour_count"]
                        self._fire(pending)
                        pending = None
                    self._fire(Snapshot(step, self.time_of(step), st, cfg, sim))
                    self.progress.update(step)
                    if time.monotonic() - self._last_ckpt_wall >= ckpt_every and step < end:
                        self.checkpoint()
                if step >= end:
                    status = "completed"
                else:
                    status, exit_code = "interrupted", 128 + int(self.stop_signal)
                    reason = f"{_signal_name(self.stop_signal)} at t = {self.time_of(step):.6g}"
                for w in self.opened:
                    w.flush()
                self.checkpoint()
            except _Blowup as exc:
                status, reason, exit_code = "failed", str(exc), EXIT_FAILED
            except _HardStop as exc:
                status, exit_code = "interrupted", 128 + int(exc.signum)
                ck = self.last_checkpoint
                reason = (f"second {_signal_name(exc.signum)}: stopped at once without a new "
                          "checkpoint; a resume continues from "
                          + (f"t = {ck['t']:.6g}" if ck else "t = 0"))
            except KeyboardInterrupt:
                status, exit_code = "interrupted", EXIT_SIGINT
                reason = "KeyboardInterrupt: stopped without a new checkpoint"
            except Exception as exc:  # noqa: BLE001 - recorded, then reported as one line
                status, exit_code = "failed", EXIT_FAILED
                reason = f"{type(exc).__name__}: {exc}"
                self.meta["traceback"] = traceback.format_exc()
        finally:
            self._closing = True
            try:
                if self.progress is not None:
                    self.progress.close()
                self.progress = None
                if status == "running":  # an exception we did not expect left the loop
                    status, reason, exit_code = "failed", "unexpected stop", EXIT_FAILED
                self._update_meta(status, reason)
                self._close_writers(self.meta)
                try:
                    self._write_meta()
                except Exception as exc:  # noqa: BLE001
                    self.log(f"writing {RUN_JSON} failed: {exc}")
            finally:
                self._restore_signals()
        where = display_path(self.folder)
        if status == "completed":
            m = self.meta
            rate = m.get("agent_steps_per_s")
            msg = (f"completed {cfg.name} in {where} (t = {m['t']:.6g}, "
                   f"{m['wall_time_s']:.1f} s" + (f", {rate:.3g} agent-steps/s" if rate else "") + ")"
                   + "".join(f"\n    {line}" for line in final_summary(self.folder)))
        elif status == "interrupted":
            msg = f"interrupted ({reason}); resume with:\n    {self.resume_command}"
        else:
            msg = f"run failed: {reason}; see {display_path(self.folder / RUN_JSON)}"
        return RunResult(status, exit_code, self.folder, msg)


def run(cfg, out=None, *, resume: bool = False, force: bool = False, writers=None,
        progress: str = "auto", resume_command: str | None = None,
        command: list[str] | None = None, log_result: bool = True) -> RunResult:
    """Run ``cfg`` (a :class:`~taichi_school.config.RunConfig`) into ``out``
    (default :func:`default_run_folder`).

    ``resume``: continue the run in ``out`` from its checkpoint; ``force``:
    remove a previous run's files first. ``writers``: the list of
    :class:`Writer` (default :func:`default_writers`). ``progress``: "auto"
    (a tqdm bar when stderr is a terminal, else log lines), "bar", "log" or
    "none". ``resume_command`` is the command printed on interruption
    (default ``taichi-school run <folder> --resume``).

    Returns a :class:`RunResult`; raises :class:`RunError` for a mistake in
    how the run was asked for (nothing is changed then).
    """
    if resume and force:
        raise RunError("--resume and --force exclude each other: --resume continues the run in the "
                       "folder, --force starts it over")
    folder = Path(out) if out is not None else default_run_folder(cfg)
    if writers is None:
        writers = default_writers(cfg, folder)
    job = _Run(cfg, folder, resume=resume, force=force, writers=writers, progress=progress,
               resume_command=resume_command, command=command)
    try:
        result = job.execute()
    except RunError:
        if getattr(job, "_created_folder", False):
            _remove_if_empty(folder)
        raise
    if log_result and result.message:
        print(f"taichi-school: {result.message}", file=sys.stderr, flush=True)
    return result
