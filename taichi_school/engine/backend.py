"""The one place where Taichi is initialised.

Every entry point (``Simulation``, the renderer, the CLI) calls
:func:`init_taichi` with the ``backend`` section of a config; nothing in the
package calls ``ti.init`` at import time. Calling it again with the same
settings is free; calling it with different settings re-initialises Taichi,
which invalidates every field created before (Taichi allows one runtime per
process).

Taichi's own lines stay off stdout, which holds only the package's output: the
version banner that ``import taichi`` prints is switched off with Taichi's
``ENABLE_TAICHI_HEADER_PRINT=0`` (set here and in ``taichi_school/__init__.py``
unless the user set it), and the ``[Taichi] Starting on arch=...`` line that
``ti.init`` prints is dropped (anything else ``ti.init`` prints goes to stderr).
"""
from __future__ import annotations

import contextlib
import functools
import io
import os
import sys
from dataclasses import dataclass

#: Taichi's switch for the banner ``[Taichi] version 1.7.4, llvm ...`` at import
#: (read by ``taichi/_lib/utils.py``); "0" turns it off.
HEADER_VARIABLE = "ENABLE_TAICHI_HEADER_PRINT"
#: The start of the line ``ti.init`` prints on stdout (``[Taichi] Starting on arch=x64``).
STARTING_LINE = "[Taichi] Starting on arch="

#: Taichi's own variable for the offline cache's folder; when the user sets it, it is used.
CACHE_VARIABLE = "TI_OFFLINE_CACHE_FILE_PATH"

ARCHES = ("cpu", "cuda", "vulkan", "metal")
PRECISIONS = ("f64", "f32")


@dataclass(frozen=True)
class BackendSettings:
    """The settings Taichi was initialised with (``cfg.backend``'s): ``arch`` ("cpu",
    "cuda", "vulkan", "metal"), ``precision`` ("f64", "f32"), ``threads`` (the CPU thread
    pool; None: every core) and ``debug`` (Taichi's bounds checks)."""
    arch: str = "cpu"
    precision: str = "f64"
    threads: int | None = None
    debug: bool = False


_current: BackendSettings | None = None
#: How many times Taichi was initialised in this process: each (re)initialisation
#: frees every field made before it (see :func:`generation`).
_generation = 0


def import_taichi():
    """The ``taichi`` module, imported without its version banner on stdout (the first
    import prints it unless :data:`HEADER_VARIABLE` is "0"; a value the user set is kept)."""
    os.environ.setdefault(HEADER_VARIABLE, "0")
    import taichi
    return taichi


def _quiet_init(ti, **kwargs) -> None:
    """``ti.init(**kwargs)`` with its stdout captured: the :data:`STARTING_LINE` line is
    dropped, any other line is passed on to stderr."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            ti.init(**kwargs)
    finally:
        rest = [line for line in captured.getvalue().splitlines() if not line.startswith(STARTING_LINE)]
        if rest:
            print("\n".join(rest), file=sys.stderr, flush=True)


def kernel_cache_dir(taichi_version: str) -> str:
    """The folder of Taichi's offline cache of compiled kernels for this package:
    ``$TI_OFFLINE_CACHE_FILE_PATH`` when set, else
    ``$XDG_CACHE_HOME/taichi-school/taichi-<version>`` (``~/.cache/...`` without
    ``XDG_CACHE_HOME``). A folder of its own, one per Taichi version: Taichi's shared
    default (``~/.cache/taichi/ticache``) evicts the least recently used kernels once all
    Taichi programs together pass 100 MB. Taichi keys every entry by the kernel's
    compiled IR, the backend settings and its own version, so an edited kernel is
    compiled again and a stale entry is never used; deleting the folder is always safe."""
    explicit = os.environ.get(CACHE_VARIABLE)
    if explicit:
        return explicit
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "taichi-school", f"taichi-{taichi_version}")


def _check_names(arch: str, precision: str) -> None:
    """Raise ValueError for an ``arch`` or ``precision`` that is not one of
    :data:`ARCHES` or :data:`PRECISIONS`."""
    if arch not in ARCHES:
        raise ValueError(f"backend.arch = {arch!r} is not one of {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise ValueError(f"backend.precision = {precision!r} is not one of {', '.join(PRECISIONS)}")


def _init_options(ti, wanted: BackendSettings) -> dict:
    """The keyword arguments of ``ti.init`` for ``wanted``."""
    arch = wanted.arch
    options = dict(
        arch=getattr(ti, arch),
        default_fp=ti.f64 if wanted.precision == "f64" else ti.f32,
        default_ip=ti.i32,
        debug=wanted.debug,
        log_level=ti.WARN,
        offline_cache=True,
    )
    if not os.environ.get(CACHE_VARIABLE):  # (where it is set, Taichi reads it, and warns if told again)
        options["offline_cache_file_path"] = kernel_cache_dir(".".join(map(str, ti.__version__)))
    if wanted.threads is not None and arch == "cpu":
        options["cpu_max_num_threads"] = int(wanted.threads)
    if arch == "cpu":
        # Taichi's own CFG passes (store-to-load forwarding, dead stores) took half the
        # compile time of the CPU stepping kernel; LLVM does the same work, so without them
        # the kernels compile faster, run as fast and give the same bits. GPUs keep
        # Taichi's default.
        options["cfg_optimization"] = False
    return options


def _check_float64(arch: str, precision: str) -> None:
    """Raise ValueError when ``precision`` is "f64" and the ``arch`` device has no float64."""
    if precision != "f64":
        return
    if arch == "metal":
        # Metal has no float64 at all; fail here rather than deep inside a kernel compile.
        raise ValueError("backend.precision = 'f64' is not supported on arch 'metal'; use 'f32'")
    if arch == "vulkan":
        # Ask the device (engine.devices): many Vulkan devices run f64, some do not.
        from .devices import vulkan_capabilities
        caps = vulkan_capabilities()
        if caps is not None and not caps.get("spirv_has_float64"):
            raise ValueError("backend.precision = 'f64': this Vulkan device has no float64 "
                             "(spirv_has_float64 = 0); use backend.precision = 'f32'")


def _check_device_found(ti, arch: str) -> None:
    """Raise RuntimeError when Taichi, asked for ``arch``, started on the CPU instead (it
    falls back silently when the device is missing; a user who asked for a GPU must be
    told)."""
    if arch != "cpu" and ti.lang.impl.current_cfg().arch == ti.cpu:
        raise RuntimeError(f"backend.arch = {arch!r} was requested but Taichi found no such device "
                           "(it fell back to the CPU); choose backend.arch = 'cpu'")


def init_taichi(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
                debug: bool = False) -> BackendSettings:
    """Initialise Taichi, once per process for the same settings.

    Calling it again with other settings initialises Taichi again, which frees every
    field made before (see :func:`generation`).

    Parameters
    ----------
    arch : str, optional
        "cpu", "cuda", "vulkan" or "metal".
    precision : str, optional
        "f64" or "f32": Taichi's ``default_fp``, so float literals in kernels follow the
        field precision.
    threads : int or None, optional
        The CPU thread pool (ignored on GPUs); None: every core.
    debug : bool, optional
        Taichi's debug mode (bounds checks).

    Returns
    -------
    BackendSettings
        The active settings.

    Raises
    ------
    ValueError
        An unknown arch or precision, or f64 on a device without float64.
    RuntimeError
        Taichi found no device of a GPU ``arch`` (Taichi is then left on the CPU and
        :func:`current` is None).
    """
    global _current, _generation
    ti = import_taichi()
    _check_names(arch, precision)
    wanted = BackendSettings(arch, precision, threads, debug)
    if _current == wanted:
        return _current
    options = _init_options(ti, wanted)
    _check_float64(arch, precision)
    _quiet_init(ti, **options)
    _generation += 1
    _current = None  # (until the device is known to be the one asked for)
    _check_device_found(ti, arch)
    _current = wanted
    return _current


def generation() -> int:
    """The number of times :func:`init_taichi` initialised Taichi in this process. Taichi
    frees every field when it is initialised again (other settings: arch, precision,
    threads), so an object holding fields records this number and refuses to run once
    it changed, instead of touching freed memory."""
    return _generation


def current() -> BackendSettings | None:
    """The settings Taichi was last initialised with, or None."""
    return _current


def real_dtype(precision: str):
    """Taichi's f64 or f32 for ``precision`` ("f64" or "f32")."""
    ti = import_taichi()
    return ti.f64 if precision == "f64" else ti.f32


def numpy_real(precision: str):
    import numpy as np
    return np.float64 if precision == "f64" else np.float32


@functools.lru_cache(maxsize=None)
def kernels_digest() -> str:
    """The first 12 hex digits of the SHA-256 of the Taichi kernels' sources
    (``taichi_school.kernels``, file by file in name order): which kernels computed a
    result, whether the package is installed or a checkout, released or not."""
    import hashlib
    from pathlib import Path

    from .. import kernels
    digest = hashlib.sha256()
    for path in sorted(Path(kernels.__file__).parent.glob("*.py")):
        digest.update(path.name.encode("utf-8") + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def versions() -> dict:
    """Versions of everything that shapes a result (for run metadata): the package, its
    kernels (:func:`kernels_digest`), Taichi, NumPy, Python, and the host and process."""
    import platform

    import numpy as np

    from ..version import __version__
    ti = import_taichi()
    return {
        "taichi_school": __version__,
        "kernels": kernels_digest(),
        "taichi": ".".join(map(str, ti.__version__)),
        "numpy": np.__version__,
        "python": platform.python_version(),
        "host": platform.node(),
        "pid": os.getpid(),
    }
