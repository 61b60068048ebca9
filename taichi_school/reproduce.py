"""``taichi-school reproduce FIG``: one command per figure of Ito & Uchida (gravity).

For figure FIG (``fig1`` ... ``fig6``, or ``all``) at scale S (``smoke``, ``laptop`` or
``paper``, the sweep file itself) it

1. creates or updates the figure's sweep (its scale S) in the data space
   ``renders/reproduce/FIG-S/sweep/`` and runs what is missing (resumable: a second
   call after an interrupt continues; with an executor that leaves the jobs queued, such
   as ``--executor slurm`` without ``--wait``, it returns before the figure). The sweep is
   ``configs/sweeps/paper/FIG.yaml``, except that Fig. 3 is measured on Fig. 2's runs (the paper's Fig. 3 is the same
   ensemble as Fig. 2's N_u = 1 and 3): ``reproduce fig3`` runs ``fig2.yaml`` in
   ``renders/reproduce/fig2-S/sweep/`` (what it lacks) and draws from the N_u it shows,
   so the two figures cost one sweep;
2. measures it (:func:`taichi_school.analysis.table.analyze_runs` with the sweep's
   ``measure`` window and fit range; groups never pool unlike runs);
3. writes into ``renders/reproduce/FIG-S/``: ``FIG.png`` and ``FIG.pdf`` (the paper's
   panels: :mod:`taichi_school.analysis.plots`, or for Fig. 1 the snapshot panels of
   :mod:`taichi_school.render.figure`), ``table.csv`` (every plotted value with its error
   and sample count) and ``report.md`` (what was run: scale, samples, times, window, wall
   time, agent-steps per second, versions; the figure; the notes of the analysis).

The scales: ``paper`` is the paper's (N = 3000, its times and sample counts); ``laptop``
keeps N = 3000 and the box with fewer samples, fewer points and shorter runs, its window
moved to the end of the shorter run (said on the figure and in the report); ``smoke``
proves the pipeline in a minute or two (small N, short t), not the physics.
"""
from __future__ import annotations

import csv
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from .errors import RunError, UsageError
from .sweep.registry import DEFAULT_EXECUTOR

__all__ = ["FIGURES", "SCALES", "FigureSpec", "Execution", "reproduce", "reproduction_folder"]

SCALES = ("smoke", "laptop", "paper")


@dataclass(frozen=True)
class FigureSpec:
    """One figure of the paper and how it is made.

    Parameters
    ----------
    name : str
        ``fig1`` ... ``fig6``.
    what : str
        What it shows.
    kind : str
        The plot (:data:`taichi_school.analysis.plots.FIGURES`), or "snapshots".
    columns : tuple of str
        The group columns of its table.csv.
    sweep : str, optional
        The sweep whose runs it draws (``configs/sweeps/paper/<sweep>.yaml``); "" for
        its own name.
    N_u : tuple of int or None, optional
        The N_u values it shows; None: every one of the sweep.
    """
    name: str
    what: str
    kind: str
    columns: tuple
    sweep: str = ""
    N_u: tuple | None = None

    @property
    def sweep_name(self) -> str:
        """The sweep whose runs the figure draws."""
        return self.sweep or self.name

    @property
    def shares_runs(self) -> bool:
        """Whether the figure draws another figure's runs (Fig. 3: Fig. 2's)."""
        return self.sweep_name != self.name


@dataclass(frozen=True)
class Execution:
    """How the sweeps of :func:`reproduce` run.

    Parameters
    ----------
    executor : str, optional
        A registered executor's name (:func:`taichi_school.sweep.registry.executor_names`).
    settings : mapping, optional
        Its settings by name (``jobs``, ``progress``; ``wait``, ``partition`` ...), passed to
        :func:`taichi_school.sweep.run.run_sweep`.
    dry_run : bool, optional
        Only print each figure's jobs and time estimate.
    """
    executor: str = DEFAULT_EXECUTOR
    settings: Mapping = field(default_factory=dict)
    dry_run: bool = False


@dataclass(frozen=True)
class _Target:
    """One figure at one scale: its ``spec``, the ``scale``, the output ``folder`` and the
    data space ``data`` of the sweep it draws."""
    spec: FigureSpec
    scale: str
    folder: Path
    data: Path


@dataclass
class _Measurement:
    """What a figure is drawn from: the sweep's ``plan``, the ``jobs`` whose runs it shows,
    the ``analysis`` (:class:`taichi_school.analysis.table.Analysis`) and its ``groups``,
    the status ``rows`` of those jobs, the averaging ``window`` and MSD ``fit_range``
    [tau0], the ``notes`` of the analysis and the run folders to draw (``runs``, in the
    grid's order)."""
    plan: object
    jobs: list
    analysis: object
    groups: list
    rows: list
    window: tuple
    fit_range: tuple
    notes: list
    runs: list


_KEYS = ("N_u", "lambda", "zeta", "N", "window_start", "window_end")
FIGURES = {
    "fig1": FigureSpec("fig1", "snapshots at the end of the run, N_u = 1 and 3", "snapshots",
                       ("P", "M", "R_o")),
    "fig2": FigureSpec("fig2", "p_m, the fraction of rotating clusters, vs zeta", "pm",
                       ("n_samples", "n_used", "n_rotating", "p_m", "p_m_low", "p_m_high")),
    "fig3": FigureSpec("fig3", "P, M, R_o, S_1, S_2, S_3 vs zeta and the cylinder prediction",
                       "order-size", ("P", "M", "R_o", "S_1", "S_2", "S_3", "w", "M_cylinder"),
                       sweep="fig2", N_u=(1, 3)),
    "fig4": FigureSpec("fig4", "the density f(x_P, z) on the vertical cross-section", "density",
                       ("n_used",)),
    "fig5": FigureSpec("fig5", "the vertical MSD; gamma and D_z vs zeta", "msd", ("D_z", "gamma")),
    "fig6": FigureSpec("fig6", "the vortex-axis angle: mean |Theta_z| vs zeta", "axis",
                       ("abs_Theta_z",)),
}


def reproduction_folder(fig: str, scale: str) -> Path:
    """The default output folder of a figure.

    Parameters
    ----------
    fig : str
        ``fig1`` ... ``fig6``.
    scale : str
        ``smoke``, ``laptop`` or ``paper``.

    Returns
    -------
    pathlib.Path
        ``renders/reproduce/<fig>-<scale>``, relative to the current directory.
    """
    return Path("renders") / "reproduce" / f"{fig}-{scale}"


def data_space(spec: FigureSpec, scale: str, folder: Path, *, own: bool = False) -> Path:
    """The sweep data space of figure ``spec`` drawn into ``folder``.

    Parameters
    ----------
    spec : FigureSpec
        The figure.
    scale : str
        ``smoke``, ``laptop`` or ``paper``.
    folder : pathlib.Path
        The figure's output folder.
    own : bool, optional
        A single figure with ``--out``: always ``folder/sweep``.

    Returns
    -------
    pathlib.Path
        ``folder/sweep``, or for a figure that draws another figure's runs (Fig. 3:
        Fig. 2's) that figure's, ``<folder's parent>/<sweep>-<scale>/sweep``.
    """
    if own or not spec.shares_runs:
        return Path(folder) / "sweep"
    return Path(folder).parent / f"{spec.sweep_name}-{scale}" / "sweep"


def _check(fig: str, scale: str) -> list[str]:
    if scale not in SCALES:
        raise UsageError(f"--scale {scale!r}: choose one of {', '.join(SCALES)}")
    if fig == "all":
        return list(FIGURES)
    if fig not in FIGURES:
        raise UsageError(f"{fig!r}: no such figure; choose one of {', '.join(FIGURES)} or all")
    return [fig]


def reproduce(fig: str, scale: str = "smoke", *, out=None, executor: str = DEFAULT_EXECUTOR,
              dry_run: bool = False, log=None, **settings) -> int:
    """Reproduce a figure of the paper (see the module).

    Parameters
    ----------
    fig : str
        ``fig1`` ... ``fig6``, or ``all``.
    scale : {"smoke", "laptop", "paper"}, optional
        The sweep's scale.
    out : str or Path, optional
        The output folder (default: ``renders/reproduce/<fig>-<scale>``; the runs go to
        ``out/sweep``); with ``all``, ``out/<fig>-<scale>`` per figure.
    executor : str, optional
        A registered executor's name.
    dry_run : bool, optional
        Only print each figure's jobs, agent-steps and time estimate.
    log : callable, optional
        ``log(message)`` for the lines of progress (default: ``taichi-school: ...`` on stderr).
    **settings
        The executor's settings by name (``jobs=2, progress="log"``; ``wait=True`` ...).

    Returns
    -------
    int
        0 when every figure was drawn (or its jobs left queued with the executor), 1 when
        some sample did not complete (the figure is then drawn from those that did, and the
        report says so), 130/143 after a signal.

    Raises
    ------
    UsageError
        For an unknown figure, scale, executor or setting, or without matplotlib (before
        anything runs).
    """
    log = log or (lambda m: print(f"taichi-school: {m}", file=sys.stderr, flush=True))
    names = _check(fig, scale)
    if not dry_run:  # before hours of runs, not after them
        from .analysis.plots import require_matplotlib
        require_matplotlib()
    how = Execution(executor, dict(settings), dry_run)
    code = 0
    for name in names:
        folder = Path(out) / f"{name}-{scale}" if out is not None and fig == "all" else \
            Path(out) if out is not None else reproduction_folder(name, scale)
        data = data_space(FIGURES[name], scale, folder, own=out is not None and fig != "all")
        code = max(code, _one(_Target(FIGURES[name], scale, folder, data), how, log))
        if code >= 128:
            break
    return code


def _one(target: _Target, how: Execution, log) -> int:
    import time

    from .sweep.run import run_sweep
    spec, scale, data = target.spec, target.scale, target.data
    sweep_name = f"paper/{spec.sweep_name}"
    t0 = time.monotonic()
    result = run_sweep(sweep_name, data, executor=how.executor, dry_run=how.dry_run,
                       scale=None if scale == "paper" else scale, **how.settings)
    if how.dry_run:
        print(f"{spec.name} ({scale}): {spec.what}")
        if spec.shares_runs:
            print(f"(drawn from the runs of {spec.sweep_name}'s sweep, configs/sweeps/{sweep_name}.yaml, "
                  f"in {data}: the two figures share them" +
                  (f"; it shows N_u = {', '.join(map(str, spec.N_u))})" if spec.N_u else ")"))
        print(result.text)
        return 0
    if result.exit_code >= 128:
        return result.exit_code
    if not result.finished:
        log(f"{spec.name}: jobs submitted; run the same command with --wait (or again once "
            "they have ended) to draw the figure")
        return 0
    wall = time.monotonic() - t0
    return _draw(target, result.plan, wall, log)


def _shown(spec: FigureSpec, plan) -> list:
    """The jobs of ``plan`` whose runs figure ``spec`` draws (its N_u values)."""
    if spec.N_u is None:
        return list(plan.jobs)
    return [j for j in plan.jobs if int(j.config.model.N_u) in spec.N_u]


def _measure(target: _Target, plan) -> _Measurement:
    """Analyse the runs of ``plan`` that figure ``target`` shows (the sweep's ``measure``
    window and fit range) and read their status."""
    from .analysis.rundata import find_run_folders
    from .analysis.table import DEFAULT_FIT_RANGE, DEFAULT_WINDOW, GROUP_KEYS, analyze_runs, group_rows
    from .sweep.status import sweep_status
    spec = target.spec
    m = plan.spec.measure
    window = tuple(m.window) if m.window else DEFAULT_WINDOW
    fit_range = tuple(m.fit_range) if m.fit_range else DEFAULT_FIT_RANGE
    notes: list[str] = []
    jobs = _shown(spec, plan)
    wanted = {j.path.resolve() for j in jobs}
    runs = [r for r in find_run_folders([target.data]) if Path(r).resolve() in wanted]
    analysis = analyze_runs(runs, window=window, fit_range=fit_range, single_since=m.single_since,
                            want_density=spec.kind == "density", warn=notes.append,
                            skip_unreadable=True)
    groups = group_rows(analysis.rows, GROUP_KEYS)
    found = {Path(r).resolve() for r in runs}
    ordered = [j.path for j in jobs if j.path.resolve() in found]  # the grid's order: the paper's
    rows = [r for r in sweep_status(target.data)
            if spec.N_u is None or r.point.get("model.N_u", spec.N_u[0]) in spec.N_u]
    return _Measurement(plan, jobs, analysis, groups, rows, window, fit_range, notes, ordered)


def _draw(target: _Target, plan, wall: float, log) -> int:
    spec, folder = target.spec, target.folder
    m = _measure(target, plan)
    paths = _figure(target, m)
    if spec.kind == "density":
        table = _write_density_table(folder / "table.csv", m.analysis)
    else:
        table = _write_table(spec, folder / "table.csv", m.groups)
    complete = all(r.counts["completed"] == r.samples for r in m.rows)
    report = _write_report(target, m, wall, paths)
    log(f"{spec.name} ({target.scale}): wrote " + ", ".join(str(p) for p in [*paths, table, report]))
    if not complete:
        log(f"{spec.name}: not every sample completed; the figure shows those that did (see "
            f"{report}); run the command again to go on")
    return 0 if complete else 1


def _window_note(plan, window) -> str:
    t_end = max(j.config.integrator.duration for j in plan.jobs)
    return f"t in [{window[0]:g}, {window[1]:g}] of runs to t = {t_end:g}"


def _figure(target: _Target, m: _Measurement) -> list[Path]:
    spec, scale, folder, window = target.spec, target.scale, target.folder, m.window
    if spec.kind == "snapshots":
        from .render.figure import snapshot_figure
        png = snapshot_figure(m.runs, folder / f"{spec.name}.png",
                              title=f"{spec.name} ({scale} scale)")
        import imageio.v3 as iio
        pdf = folder / f"{spec.name}.pdf"
        _png_to_pdf(iio.imread(png), pdf)
        return [png, pdf]
    from .analysis.plots import make_figure, save_figure
    title = None if scale == "paper" else \
        f"{spec.name}, {scale} scale: window t in [{window[0]:g}, {window[1]:g}]"
    fig = make_figure(spec.kind, m.analysis, m.groups, title=title)
    return save_figure(fig, folder / spec.name)


def _png_to_pdf(image, path: Path) -> None:
    from .analysis.plots import require_matplotlib
    Figure = require_matplotlib()
    h, w = image.shape[:2]
    fig = Figure(figsize=(w / 150, h / 150))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(image)
    ax.set_axis_off()
    fig.savefig(path)


def _number(x):
    if isinstance(x, float) and not math.isfinite(x):
        return ""
    return x


def _write_table(spec: FigureSpec, path: Path, groups) -> Path:
    """One row per group: the state point, then per value its mean, ``_err`` (standard
    error over samples, or the fit/interval columns) and ``_n`` (samples)."""
    from .files import atomic_write
    header = list(_KEYS)
    for c in spec.columns:
        if c in ("n_samples", "n_used", "n_rotating", "p_m", "p_m_low", "p_m_high", "M_cylinder"):
            header.append(c)
        else:
            header += [c, f"{c}_err", f"{c}_n"]
    records = []
    for g in groups:
        rec = {k: g.get(k) for k in _KEYS}
        if isinstance(rec["N"], float):
            rec["N"] = int(rec["N"])
        for c in spec.columns:
            if c in header and f"{c}_n" not in header:
                rec[c] = g.get(c)
            else:
                n = g.get(f"{c}_n") or 0
                std = g.get(f"{c}_std")
                rec[c] = g.get(c)
                rec[f"{c}_err"] = std / math.sqrt(n) if std is not None and n > 1 else float("nan")
                rec[f"{c}_n"] = n
        records.append(rec)
    with atomic_write(path, "w", encoding="utf-8") as handle:
        w = csv.DictWriter(handle, fieldnames=header)
        w.writeheader()
        for rec in records:
            w.writerow({k: _number(rec.get(k)) for k in header})
    return path


def _jobs_wall(jobs) -> float:
    """Seconds of every session of every job (their run.json ``wall_time_s``; a job without
    a readable one counts 0)."""
    from .runfolder import read_run_json
    total = 0.0
    for j in jobs:
        try:
            total += float(read_run_json(j.path)["wall_time_s"] or 0.0)
        except (RunError, ValueError, KeyError, TypeError):  # TypeError: no run.json (None)
            pass
    return total


def _write_density_table(path: Path, analysis) -> Path:
    """Fig. 4's plotted values: per panel (state point) and bin, the bin centre (x_P, z)
    [r_e], the density f [r_e^-2] (the map normalised to 1) and the samples (n)."""
    from .analysis.plots import density_panels, state_keys
    from .files import atomic_write
    keys = state_keys(analysis.rows)
    header = [k for k in _KEYS if k not in ("window_start", "window_end")] + ["x_P", "z", "f", "n"]
    with atomic_write(path, "w", encoding="utf-8") as handle:
        w = csv.writer(handle)
        w.writerow(header)
        for row, f, ref, n in density_panels(analysis, keys):
            xc = 0.5 * (ref["x_edges"][1:] + ref["x_edges"][:-1])
            zc = 0.5 * (ref["z_edges"][1:] + ref["z_edges"][:-1])
            for i, x in enumerate(xc):
                for k, z in enumerate(zc):
                    w.writerow([row.get(c) for c in header[:4]] + [f"{x:.6g}", f"{z:.6g}", f"{f[i, k]:.6g}", n])
    return path


def _run_lines(target: _Target, m: _Measurement, wall: float) -> list[str]:
    """The report's "What was run" items: the sweep, the window, the wall time, the versions."""
    from .engine.backend import versions
    spec, scale, jobs = target.spec, target.scale, m.jobs
    rates = [r for row in m.rows for r in row.rates]
    steps = sum(j.agent_steps for j in jobs)
    t_end = max(j.config.integrator.duration for j in jobs)
    n = jobs[0].config.model.N
    return [f"- sweep `configs/sweeps/paper/{spec.sweep_name}.yaml`, scale `{scale}`, data space "
            f"`{target.data}`" + (f" (shared with {spec.sweep_name}; this figure shows N_u = "
                                   f"{', '.join(map(str, spec.N_u))})" if spec.shares_runs else "") + ": "
            f"{len(jobs)} job(s), {sum(j.count for j in jobs)} sample(s), N = {n}, runs to t = {t_end:g} "
            f"(dt = {jobs[0].config.integrator.dt:g}); {steps:.3g} agent-steps in all",
            f"- averaging window: {_window_note(m.plan, m.window)}; MSD fit range [{m.fit_range[0]:g}, "
            f"{m.fit_range[1]:g}]" + ("" if scale == "paper" else
                                      " (the paper: [2500, 3000] of runs to 3000, or its long runs; "
                                      "this scale moves the window to the end of its shorter runs)"),
            f"- wall time: {_jobs_wall(jobs) / 3600:.2f} h of job runs in all (this command: {wall:.0f} s); "
            "agent-steps/s of the jobs: "
            + (f"{min(rates):.3g} - {max(rates):.3g}" if rates else "n/a"),
            "- versions: " + ", ".join(f"{k} {v}" for k, v in versions().items())]


def _write_report(target: _Target, m: _Measurement, wall: float, paths: list) -> Path:
    """``report.md`` in the figure's folder: what was run, the samples, the table, the notes."""
    from .files import atomic_write
    from .sweep.status import format_status
    spec, scale = target.spec, target.scale
    lines = [f"# {spec.name}: {spec.what} ({scale} scale)", "",
             f"![{spec.name}]({paths[0].name})", "",
             "## What was run", "",
             *_run_lines(target, m, wall), "",
             "## Samples", "", "```", format_status(m.rows), "```", "",
             "## Table", "", f"[table.csv](table.csv): {len(m.groups)} row(s), one per state point.", ""]
    if scale == "smoke":
        lines += ["The smoke scale proves the pipeline (sweep, analysis, figure), not the physics: "
                  "its schools are small and its runs short.", ""]
    if m.notes:
        lines += ["## Notes of the analysis", ""] + [f"- {n}" for n in m.notes] + [""]
    path = target.folder / "report.md"
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines))
    return path
