"""What a Vulkan device can do, asked of the device itself.

Taichi 1.7.4's Python API has no getter for device capabilities (the program's
``get_device_caps()`` is opaque, and ``is_extension_supported(vulkan, data64)`` says
False even on devices that run f64 kernels), so :func:`vulkan_capabilities` asks through
Taichi's own C API, shipped in the wheel (``taichi/_lib/c_api/lib/libtaichi_c_api.so``):
``ti_create_runtime(TI_ARCH_VULKAN)`` and ``ti_get_runtime_capabilities``. It runs in a
child process (``python -m taichi_school.engine.devices``), so that second runtime never
shares a process with the engine's; about a second, once per process that asks.
"""
from __future__ import annotations

import ctypes
import functools
import importlib.util
import json
import os
import subprocess
import sys

__all__ = ["vulkan_capabilities", "vulkan_has_float64", "CAPABILITY_NAMES"]

TI_ARCH_VULKAN = 1
#: TiCapability of Taichi's C API (taichi_core.h), by value.
CAPABILITY_NAMES = {
    1: "spirv_version", 2: "spirv_has_int8", 3: "spirv_has_int16", 4: "spirv_has_int64",
    5: "spirv_has_float16", 6: "spirv_has_float64", 7: "spirv_has_atomic_int64",
    8: "spirv_has_atomic_float16", 9: "spirv_has_atomic_float16_add",
    10: "spirv_has_atomic_float16_minmax", 11: "spirv_has_atomic_float",
    12: "spirv_has_atomic_float_add", 13: "spirv_has_atomic_float_minmax",
    14: "spirv_has_atomic_float64", 15: "spirv_has_atomic_float64_add",
    16: "spirv_has_atomic_float64_minmax", 17: "spirv_has_variable_ptr",
    18: "spirv_has_physical_storage_buffer", 19: "spirv_has_subgroup_basic",
    20: "spirv_has_subgroup_vote", 21: "spirv_has_subgroup_arithmetic",
    22: "spirv_has_subgroup_ballot", 23: "spirv_has_non_semantic_info",
    24: "spirv_has_no_integer_wrap_decoration",
}
_PREFIX = "CAPABILITIES "


class _CapabilityLevel(ctypes.Structure):
    _fields_ = [("capability", ctypes.c_uint32), ("level", ctypes.c_uint32)]


def _c_api_library() -> str:
    spec = importlib.util.find_spec("taichi")  # found, not imported
    if spec is None or spec.origin is None:
        raise OSError("taichi is not installed")
    return os.path.join(os.path.dirname(spec.origin), "_lib", "c_api", "lib", "libtaichi_c_api.so")


def _capabilities_here() -> dict | None:
    lib = ctypes.CDLL(_c_api_library())
    lib.ti_create_runtime.restype = ctypes.c_void_p
    lib.ti_create_runtime.argtypes = [ctypes.c_uint32, ctypes.c_uint32]
    lib.ti_get_runtime_capabilities.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32),
                                                ctypes.POINTER(_CapabilityLevel)]
    lib.ti_destroy_runtime.argtypes = [ctypes.c_void_p]
    runtime = lib.ti_create_runtime(TI_ARCH_VULKAN, 0)
    if not runtime:
        return None
    try:
        n = ctypes.c_uint32(0)
        lib.ti_get_runtime_capabilities(runtime, ctypes.byref(n), None)
        levels = (_CapabilityLevel * n.value)()
        lib.ti_get_runtime_capabilities(runtime, ctypes.byref(n), levels)
        return {CAPABILITY_NAMES.get(c.capability, str(c.capability)): int(c.level) for c in levels}
    finally:
        lib.ti_destroy_runtime(runtime)


@functools.lru_cache(maxsize=1)
def vulkan_capabilities() -> dict | None:
    """The capabilities of Vulkan device 0 (name -> level, e.g. ``spirv_has_float64: 1``),
    or None when no Vulkan device can be used (no driver, no device, no C API library)."""
    try:
        p = subprocess.run([sys.executable, "-m", "taichi_school.engine.devices"], capture_output=True,
                           text=True, timeout=120)
    except (OSError, subprocess.SubprocessError):
        return None
    for line in p.stdout.splitlines():
        if line.startswith(_PREFIX):
            return json.loads(line[len(_PREFIX):])
    return None


def vulkan_has_float64() -> bool:
    """Whether the Vulkan device runs float64 kernels (``spirv_has_float64``)."""
    caps = vulkan_capabilities()
    return bool(caps and caps.get("spirv_has_float64"))


if __name__ == "__main__":  # the child of vulkan_capabilities()
    try:
        found = _capabilities_here()
    except OSError:
        found = None
    print(_PREFIX + json.dumps(found))
