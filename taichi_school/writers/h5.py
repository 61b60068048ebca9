"""HDF5 helpers shared by the HDF5 writers: the files a run appends records to
(:class:`RecordFile`), the reopening for a resume, chunk sizes, the replica table. (The
one opener for reading is :func:`taichi_school.runfolder.open_h5`.)

Writes that cannot corrupt what was already recorded
----------------------------------------------------
A writer's HDF5 file is a :class:`RecordFile`: HDF5 reads and writes it through
h5py's ``fileobj`` driver and an :class:`_OverlayFile`, which keeps every write in
memory until :meth:`RecordFile.commit` (after each complete record). HDF5 itself
never meets a failing write, so its state stays defined whatever the disk does. A
commit first appends what lies past the file's end (a failure cuts the file back to
its old length), then overwrites in place what changed before it (a failure writes
the old bytes back). So when a write fails (ENOSPC, EFBIG, EIO) the file on disk is
the one of the last complete record, readable; the :class:`RecordFile` raises an
:class:`~taichi_school.errors.OutputError` naming the file and the OS error, writes
nothing to it any more, and its close releases HDF5 (into memory) and then the file.
"""
from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import numpy as np

from ..config.ensemble import control_parameters
from ..errors import OutputError, RunError
from ..files import LinkedFileError, check_own_file, open_own_file
from ..runfolder import open_h5


def ignore_sigxfsz() -> None:
    """Ignore SIGXFSZ (as CPython does at start-up), so that a write past the file-size
    limit (``ulimit -f``) fails with EFBIG instead of killing the process. Only the
    main thread can set a handler; elsewhere nothing changes."""
    sig = getattr(signal, "SIGXFSZ", None)
    if sig is None or threading.current_thread() is not threading.main_thread():
        return
    try:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, signal.SIG_IGN)
    except (ValueError, OSError):
        pass


def _pwrite_all(fd: int, data, offset: int) -> None:
    view = memoryview(data).cast("B")
    while len(view):
        n = os.pwrite(fd, view, offset)
        if n <= 0:  # pragma: no cover - pwrite raises rather than return 0
            raise OSError(5, "Input/output error")
        view, offset = view[n:], offset + n


def _pread_into(fd: int, view: memoryview, offset: int) -> int:
    """Read into ``view`` from ``offset``; returns the bytes read (fewer at the end of the file)."""
    done = 0
    while done < len(view):
        chunk = os.pread(fd, len(view) - done, offset + done)
        if not chunk:
            break
        view[done:done + len(chunk)] = chunk
        done += len(chunk)
    return done


class _OverlayFile:
    """The file object h5py's ``fileobj`` driver reads and writes: the file ``path``
    on disk as of the last :meth:`commit`, with every write since then kept in memory
    (``pending``, in order) and seen by every read. :meth:`commit` puts them on disk
    so that a failure leaves the file as it was (see the module)."""

    def __init__(self, path, create: bool):
        flags = os.O_RDWR | (os.O_CREAT | os.O_TRUNC if create else 0)
        # written in place: never through a symbolic link, nor into a file of several names
        self.fd = open_own_file(path, flags)
        self.disk_size = os.fstat(self.fd).st_size  # the file on disk
        self.valid = self.disk_size   # its prefix still part of the file (after truncations)
        self.size = self.disk_size    # the file HDF5 sees
        self.pos = 0
        self.pending: list[tuple[int, bytes]] = []

    # ------------------------------------------------------------ the file-object protocol
    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = 0) -> int:
        base = {0: 0, 1: self.pos, 2: self.size}[whence]
        self.pos = base + int(offset)
        return self.pos

    def tell(self) -> int:
        return self.pos

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")
        self._fill(self.pos, view)
        self.pos += len(view)
        return len(view)

    def read(self, size: int = -1) -> bytes:
        if size is None or size < 0:
            size = max(0, self.size - self.pos)
        out = bytearray(size)
        self.readinto(out)
        return bytes(out)

    def write(self, data) -> int:
        data = bytes(memoryview(data).cast("B"))
        self.pending.append((self.pos, data))
        self.pos += len(data)
        self.size = max(self.size, self.pos)
        return len(data)

    def truncate(self, size: int | None = None) -> int:
        size = self.pos if size is None else int(size)
        if size < self.size:
            self.valid = min(self.valid, size)
            self.pending = [(o, d[:size - o]) for o, d in self.pending if o < size]
        self.size = size
        return size

    def flush(self) -> None:
        """Nothing: what HDF5 flushes stays in memory until :meth:`commit`."""

    def _fill(self, offset: int, view: memoryview) -> None:
        end = offset + len(view)
        disk_end = min(self.valid, self.size, end)
        got = _pread_into(self.fd, view[:disk_end - offset], offset) if offset < disk_end else 0
        if got < len(view):
            view[got:] = bytes(len(view) - got)
        for o, d in self.pending:
            lo, hi = max(o, offset), min(o + len(d), end, self.size)
            if lo < hi:
                view[lo - offset:hi - offset] = d[lo - o:hi - o]

    # ------------------------------------------------------------ disk
    def commit(self) -> None:
        """Put the writes since the last commit on disk; raises OSError when that fails,
        after putting the file back as it was."""
        old, new = self.disk_size, self.size
        if not self.pending and new == old and self.valid == old:
            return
        fd = self.fd
        if new > old:  # 1. append: everything past the old end, zeros where nothing was written
            tail = bytearray(new - old)
            for o, d in self.pending:
                lo, hi = max(o, old), min(o + len(d), new)
                if lo < hi:
                    tail[lo - old:hi - old] = d[lo - o:hi - o]
            try:
                _pwrite_all(fd, tail, old)
            except OSError:
                self._cut(old)
                raise
        top = min(old, new)  # 2. in place, keeping the old bytes to put back on failure
        segments = []
        if self.valid < top:
            segments.append((self.valid, bytes(top - self.valid)))
        segments += [(o, d[:top - o]) for o, d in self.pending if o < top]
        undo = []
        try:
            for o, d in segments:
                before = bytearray(len(d))
                _pread_into(fd, memoryview(before), o)
                undo.append((o, before))
                _pwrite_all(fd, d, o)
        except OSError:
            for o, before in reversed(undo):
                try:
                    _pwrite_all(fd, before, o)
                except OSError:
                    pass
            self._cut(old)
            raise
        if new < old:  # 3. shrink
            os.ftruncate(fd, new)
        self.disk_size = self.valid = new
        self.pending = []

    def _cut(self, size: int) -> None:
        try:
            os.ftruncate(self.fd, size)
        except OSError:
            pass

    def close(self) -> None:
        if self.fd is not None:
            fd, self.fd = self.fd, None
            self.pending = []
            os.close(fd)


class RecordFile:
    """An HDF5 file a writer appends records to, written so that a failed write cannot
    corrupt what was already recorded (see the module).

    ``h5`` is the ``h5py.File`` (mode ``"w"``: a new file, ``"r+"``: an existing one).
    Call :meth:`commit` after each complete record: it flushes HDF5 and puts the file
    on disk. When that fails, it raises :class:`~taichi_school.errors.OutputError`
    (``note`` says what the file still holds), the file on disk stays as of the last
    commit, and every later :meth:`commit` raises that error again without writing.
    :meth:`close` closes HDF5 and then the file (committing unless a commit failed).
    """

    def __init__(self, path, mode: str = "r+"):
        if mode not in ("w", "r+"):
            raise ValueError(f"RecordFile mode must be 'w' or 'r+', got {mode!r}")
        import h5py
        ignore_sigxfsz()
        self.path = Path(path)
        self.error: OutputError | None = None
        try:
            self._store = _OverlayFile(self.path, create=mode == "w")
        except OSError as exc:  # a link there (LinkedFileError), no permission ...
            raise OutputError(self.path, exc) from None
        try:
            try:
                self.h5 = h5py.File(self._store, mode, locking=False)
            except TypeError:  # h5py without the locking option
                self.h5 = h5py.File(self._store, mode)
        except BaseException:
            self._store.close()
            raise
        if mode == "w":  # an empty HDF5 file on disk from the start
            try:
                self.commit("the file is empty")
            except BaseException:
                self.close()
                raise

    @property
    def broken(self) -> bool:
        """Whether a write to the file failed (nothing is written to it any more)."""
        return self.error is not None

    def commit(self, note: str | None = None) -> None:
        """Flush HDF5 and put the file on disk (see the class)."""
        if self.error is not None:
            raise self.error
        self.h5.flush()
        self._commit(note)

    def _commit(self, note: str | None) -> None:
        try:
            self._store.commit()
        except OSError as exc:
            self.error = OutputError(self.path, exc, note)
            raise self.error from None

    def close(self, note: str | None = None) -> None:
        """Close HDF5 (its last writes go to memory), then commit them unless a commit
        failed, then close the file. Raises :class:`OutputError` when that commit fails
        (the file is closed all the same)."""
        h5, self.h5 = getattr(self, "h5", None), None
        if h5 is None:
            return
        try:
            h5.close()
            if self.error is None:
                self._commit(note)
        finally:
            self._store.close()


def check_h5_for_resume(path, resume_count: int, *, clock: str | None = "t",
                        keep: int | None = None, what: str = "records", series=None) -> None:
    """Check, reading only, that the HDF5 file ``path`` of a resumed run can go on.

    Parameters
    ----------
    path : str or Path
        The file.
    resume_count : int
        The writer's record count in the checkpoint.
    clock : str or None
        The series whose length is the file's record count (None: not looked at); it
        must be at least ``keep`` (default ``resume_count``; ``what`` names them).
    series : callable, optional
        ``series(h5) -> names`` of datasets that must each hold ``resume_count``
        records (resizing a shorter one would pad it with records that never were).

    Raises
    ------
    RunError
        Pointing at ``--force``, when the file is missing, a link or a file of several
        names, cannot be opened or holds too few records.
    """
    path = Path(path)
    try:
        there = check_own_file(path, hard=True)
    except LinkedFileError as exc:
        raise RunError(f"cannot resume: {exc}") from None
    if not there:
        raise RunError(f"cannot resume: {path} is missing but the checkpoint counts "
                       f"{resume_count} records in it; use --force to start over")
    try:
        f = open_h5(path, "r")
    except OSError as exc:
        raise RunError(f"cannot resume: {path} cannot be opened ({exc}); use --force "
                       "to start over") from None
    keep = resume_count if keep is None else keep
    with f:
        if clock is not None:
            have = f[clock].shape[0] if clock in f else 0
            if have < keep:
                raise RunError(f"cannot resume: {path} holds {have} {what} but the checkpoint "
                               f"counts {keep}; use --force to start over")
        for name in (series(f) if series is not None else ()):
            have = f[name].shape[0]
            if have < resume_count:
                raise RunError(f"cannot resume: {path}: dataset {name} holds {have} "
                               f"records, the checkpoint counts {resume_count}; use --force")


def reopen_h5_for_resume(path, resume_count: int, *, clock: str | None = "t",
                         keep: int | None = None, what: str = "records", series=None):
    """The HDF5 file ``path`` of a resumed run as a :class:`RecordFile` (``r+``) to
    append to, once :func:`check_h5_for_resume` (the same arguments) passed; raises
    :class:`~taichi_school.errors.RunError` as it does, or when the file cannot be
    opened to write. The caller cuts its series back to ``keep`` records (default
    ``resume_count``): those beyond were written after the checkpoint."""
    check_h5_for_resume(path, resume_count, clock=clock, keep=keep, what=what, series=series)
    try:
        return RecordFile(path, "r+")
    except (OSError, OutputError) as exc:
        raise RunError(f"cannot resume: {path} cannot be opened ({exc}); use --force "
                       "to start over") from None


def chunk_rows(row_bytes: int) -> int:
    """Records per HDF5 chunk of a time series whose record takes ``row_bytes``:
    about 16 KiB a chunk, between 16 and 4096 records."""
    return int(min(4096, max(16, 16384 // max(1, row_bytes))))


# --------------------------------------------------------------------------- labelled datasets
#
# Every dataset of observables.h5 and analysis.h5 carries ``units`` and ``description``
# and has its axes labelled by HDF5 dimension scales (``ds.dims[k]``), the netCDF-4 way,
# so that ``xarray.open_dataset(path, engine="h5netcdf")`` (``group=`` for a group) gives
# named dimensions and coordinates. A dimension's scale lives in the group of the datasets
# it labels or in a group above it (where netCDF looks for it).

#: The NAME of a dimension scale that labels a dimension without coordinate values
#: (netCDF-4's own marker, followed by the size in 10 characters).
NOT_A_VARIABLE = b"This is a netCDF dimension but not a netCDF variable."

#: The ``description`` of a replica's seed in the replica table (a control parameter's is
#: its schema field's, :func:`parameter_description`).
SEED_DESCRIPTION = "32-bit seed of the replica's random numbers (its initial state)"


def describe(ds, units: str, description: str, **attrs) -> None:
    """Give ``ds`` (a dataset) its ``units`` and ``description`` attributes and ``attrs``."""
    ds.attrs["units"] = units
    ds.attrs["description"] = description
    for key, value in attrs.items():
        ds.attrs[key] = value


def coordinate(group, name: str, data=None, units: str = "1", description: str = "", **create):
    """A dataset ``name`` of ``group`` that is the dimension scale (and coordinate) of the
    dimension ``name``: ``data``, or created with ``create`` (h5py's ``create_dataset``
    keywords, e.g. an empty resizable time axis)."""
    ds = (group.create_dataset(name, data=np.asarray(data)) if data is not None
          else group.create_dataset(name, **create))
    ds.make_scale(name)
    describe(ds, units, description, dims=name)
    return ds


def dimension(group, name: str, size: int, description: str = ""):
    """A dimension ``name`` of ``size`` in ``group`` without coordinate values: a dimension
    scale named netCDF-4's way (:data:`NOT_A_VARIABLE`), which xarray shows as a dimension
    only (its ``units`` "1" and ``description`` are for h5py's readers)."""
    ds = group.create_dataset(name, shape=(int(size),), dtype=np.float32)
    ds.make_scale(NOT_A_VARIABLE + b"%10d" % int(size))
    describe(ds, "1", description or f"the dimension {name}", dims=name)
    return ds


def find_scale(group, name: str):
    """The dimension scale ``name`` of ``group`` or of the nearest group above it."""
    import h5py
    g = group
    while True:
        if name in g and isinstance(g[name], h5py.Dataset) and g[name].is_scale:
            return g[name]
        if g.name == "/":
            raise KeyError(f"no dimension scale {name!r} in {group.name} or above it")
        g = g.parent


def attach_dims(ds, dims) -> None:
    """Label axis k of ``ds`` with the dimension scale ``dims[k]`` (see :func:`find_scale`;
    a sequence of names, or one string ``"t, replica, component"``); an axis that has
    its scale already is left as it is. Also sets the ``dims`` attribute (the names
    joined by ", ")."""
    names = [d.strip() for d in dims.split(",")] if isinstance(dims, str) else list(dims)
    if len(names) != ds.ndim:
        raise ValueError(f"{ds.name}: {ds.ndim} axes, dims {names}")
    for k, name in enumerate(names):
        if ds.name.rsplit("/", 1)[-1] == name and ds.is_scale:
            continue  # a coordinate labels its own axis
        if len(ds.dims[k]) == 0:
            ds.dims[k].attach_scale(find_scale(ds.parent, name))
    ds.attrs["dims"] = ", ".join(names)


def is_record_series(ds) -> bool:
    """Whether the dataset ``ds`` of observables.h5 (or of a group's time series) is a
    time series, its first axis the records ``t``, rather than a coordinate or dimension
    (``replica``, ``N_u``, ``component`` ...): by its ``dims`` attribute, which every
    dataset the writers make carries ("t, replica, ..." for a series). A dataset without
    one counts as a series when it has an axis (files made by other tools)."""
    if ds.ndim == 0:
        return False
    dims = ds.attrs.get("dims", None)
    if dims is None:
        return True
    dims = dims.decode() if isinstance(dims, bytes) else str(dims)
    return dims.split(",")[0].strip() == "t"


def parameter_description(parameter) -> str:
    """The ``description`` attribute of a control parameter's dataset in the replica table.

    Parameters
    ----------
    parameter : taichi_school.config.ensemble.ControlParameter
        The parameter (its schema field's description, e.g. of ``model.zeta``).

    Returns
    -------
    str
        ``"<the field's description> (model.<key>)"``; ``"control parameter <key>
        (model.<key>)"`` for a field without a description.
    """
    return f"{parameter.description or 'control parameter ' + parameter.key} (model.{parameter.key})"


def write_replica_table(h5, cfg):
    """Write the replica axis of an HDF5 file.

    The coordinate ``replica`` (R,) = 0 .. R-1 in the root; every per-replica control
    parameter of ``cfg.replica_parameters()`` (N_u, lambda, zeta, in the config's table
    order; its ``description`` from :func:`parameter_description`) and the seed, each (R,)
    along it, both in the root (coordinates of the root's datasets, named by the root
    attribute ``coordinates``) and in the ``replicas`` group (its ``coordinates`` names them too).

    Parameters
    ----------
    h5 : h5py.File or h5py.Group
        The open file, writable, without these datasets yet.
    cfg : taichi_school.config.RunConfig
        The run's config (R = ``cfg.n_replicas``).

    Returns
    -------
    h5py.Group
        The ``replicas`` group.
    """
    coordinate(h5, "replica", np.arange(cfg.n_replicas, dtype=np.int64), "1",
                     "replica index r (the R axis of every time series)")
    table = dict(cfg.replica_parameters())
    table["seed"] = np.asarray(cfg.replica_seeds(), dtype=np.uint32)
    descriptions = {p.key: parameter_description(p) for p in control_parameters(type(cfg.model))}
    descriptions["seed"] = SEED_DESCRIPTION
    g = h5.create_group("replicas")
    for where in (h5, g):
        for key, values in table.items():
            ds = where.create_dataset(key, data=np.asarray(values))
            describe(ds, "1", descriptions[key])
            attach_dims(ds, ("replica",))
        where.attrs["coordinates"] = " ".join(table)
    g.attrs["description"] = ("control parameters and seed of every replica r (the R axis of "
                              "every time series)")
    return g


def refresh_session_attrs(f, cfg, meta) -> None:
    """On a resume or an extension: the root attributes that name the config (``name``,
    ``hash``, ``config``) and the run (``run``) become this session's, so an extended
    file equals one made in one go."""
    f.attrs["name"] = cfg.name or ""
    f.attrs["hash"] = cfg.hash8()
    f.attrs["config"] = cfg.canonical_json()
    if "run" in f.attrs and meta is not None:
        f.attrs["run"] = json.dumps(meta)
