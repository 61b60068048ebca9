"""The one place where Taichi is initialised.

Every entry point (``Simulation``, the renderer, the CLI) calls
:func:`init_taichi` with the ``backend`` section of a config; nothing in the
package calls ``ti.init`` at import time. Calling it again with the same
settings is free; calling it with different settings re-initialises Taichi,
which invalidates every field created before (Taichi allows one runtime per
process).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

ARCHES = ("cpu", "cuda", "vulkan", "metal")
PRECISIONS = ("f64", "f32")


@dataclass(frozen=True)
class BackendSettings:
    arch: str = "cpu"
    precision: str = "f64"
    threads: int | None = None
    debug: bool = False


_current: BackendSettings | None = None


def init_taichi(arch: str = "cpu", precision: str = "f64", threads: int | None = None,
                debug: bool = False) -> BackendSettings:
    """Initialise Taichi once for ``arch`` ("cpu", "cuda", "vulkan", "metal").

    ``precision`` ("f64" or "f32") becomes Taichi's ``default_fp``, so float
    literals in kernels follow the field precision. ``threads`` caps the CPU
    thread pool (ignored on GPUs). Returns the active settings.
    """
    global _current
    import taichi as ti

    if arch not in ARCHES:
        raise ValueError(f"backend.arch = {arch!r} is not one of {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise ValueError(f"backend.precision = {precision!r} is not one of {', '.join(PRECISIONS)}")
    wanted = BackendSettings(arch, precision, threads, debug)
    if _current == wanted:
        return _current
    kwargs = dict(
        arch=getattr(ti, arch),
        default_fp=ti.f64 if precision == "f64" else ti.f32,
        default_ip=ti.i32,
        debug=debug,
        log_level=ti.WARN,
        offline_cache=True,
    )
    if threads is not None and arch == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    if arch != "cpu" and precision == "f64" and arch in ("vulkan", "metal"):
        # Vulkan/Metal devices usually lack f64; fail here with a clear message
        # rather than deep inside a kernel compile.
        raise ValueError(f"backend.precision = 'f64' is not supported on arch {arch!r}; use 'f32'")
    ti.init(**kwargs)
    actual = ti.lang.impl.current_cfg().arch
    if arch != "cpu" and actual == ti.cpu:
        # Taichi silently falls back to the CPU when the device is missing;
        # a user who asked for a GPU must be told.
        _current = None
        raise RuntimeError(f"backend.arch = {arch!r} was requested but Taichi found no such device "
                           "(it fell back to the CPU); choose backend.arch = 'cpu'")
    _current = wanted
    return _current


def current() -> BackendSettings | None:
    """The settings Taichi was last initialised with, or None."""
    return _current


def real_dtype(precision: str):
    import taichi as ti
    return ti.f64 if precision == "f64" else ti.f32


def numpy_real(precision: str):
    import numpy as np
    return np.float64 if precision == "f64" else np.float32


def versions() -> dict:
    """Versions of everything that shapes a result (for run metadata)."""
    import platform

    import numpy as np
    import taichi as ti

    from ..version import __version__
    return {
        "taichi_school": __version__,
        "taichi": ".".join(map(str, ti.__version__)),
        "numpy": np.__version__,
        "python": platform.python_version(),
        "host": platform.node(),
        "pid": os.getpid(),
    }
