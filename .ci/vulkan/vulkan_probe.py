"""Check that Taichi really runs on Vulkan (lavapipe here) and whether f64 works.

    /work/venv/bin/python .ci/vulkan/vulkan_probe.py            # full probe
    /work/venv/bin/python .ci/vulkan/vulkan_probe.py caps       # print device caps only

Taichi 1.7.4's Python bindings expose no getter for device capabilities
(`prog.get_device_caps()` returns an opaque DeviceCapabilityConfig, and
`prog.get_graphics_device()` cannot be converted to Python), so the caps are
read through Taichi's own C API (libtaichi_c_api.so, shipped in the wheel):
ti_create_runtime(TI_ARCH_VULKAN) + ti_get_runtime_capabilities().  That
runs in a subprocess so the second Taichi runtime never shares a process with
`import taichi`.
"""

from __future__ import annotations

import ctypes
import json
import os
import subprocess
import sys

TI_ARCH_VULKAN = 1
CAP_NAMES = {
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


class _CapLevel(ctypes.Structure):
    _fields_ = [("capability", ctypes.c_uint32), ("level", ctypes.c_uint32)]


def _c_api_lib() -> str:
    # locate the wheel without importing taichi (keeps this process clean)
    import importlib.util

    spec = importlib.util.find_spec("taichi")
    root = os.path.dirname(spec.origin)
    return os.path.join(root, "_lib", "c_api", "lib", "libtaichi_c_api.so")


def vulkan_caps_inprocess() -> dict[str, int] | None:
    """Device caps of Vulkan device 0 via Taichi's C API; None if no Vulkan."""
    lib = ctypes.CDLL(_c_api_lib())
    lib.ti_create_runtime.restype = ctypes.c_void_p
    lib.ti_create_runtime.argtypes = [ctypes.c_uint32, ctypes.c_uint32]
    lib.ti_get_runtime_capabilities.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32),
                                                ctypes.POINTER(_CapLevel)]
    lib.ti_destroy_runtime.argtypes = [ctypes.c_void_p]
    rt = lib.ti_create_runtime(TI_ARCH_VULKAN, 0)
    if not rt:
        return None
    n = ctypes.c_uint32(0)
    lib.ti_get_runtime_capabilities(rt, ctypes.byref(n), None)
    arr = (_CapLevel * n.value)()
    lib.ti_get_runtime_capabilities(rt, ctypes.byref(n), arr)
    caps = {CAP_NAMES.get(c.capability, str(c.capability)): c.level for c in arr}
    lib.ti_destroy_runtime(rt)
    return caps


def vulkan_caps() -> dict[str, int] | None:
    """Same, in a subprocess.  Returns None when no Vulkan device is usable."""
    out = subprocess.run([sys.executable, __file__, "caps"], capture_output=True, text=True, timeout=120)
    for line in out.stdout.splitlines():
        if line.startswith("CAPS "):
            return json.loads(line[5:])
    return None


def vulkan_has_f64() -> bool:
    caps = vulkan_caps()
    return bool(caps and caps.get("spirv_has_float64", 0))


def main() -> int:
    if sys.argv[1:] == ["caps"]:
        print("CAPS " + json.dumps(vulkan_caps_inprocess()))
        return 0

    caps = vulkan_caps()
    print("C-API caps:", caps)
    print("spirv_has_float64:", vulkan_has_f64())

    import numpy as np
    import taichi as ti

    ti.init(arch=ti.vulkan)
    arch = ti.lang.impl.current_cfg().arch
    print("current_cfg().arch =", arch)
    if arch != ti.vulkan:
        print("FAIL: fell back to", arch)
        return 1
    print("is_extension_supported(vulkan, data64) =",
          ti._lib.core.is_extension_supported(ti._lib.core.Arch.vulkan, ti._lib.core.Extension.data64))

    n = 1024
    x = ti.field(ti.f64, shape=n)
    s = ti.field(ti.f64, shape=())

    @ti.kernel
    def fill():
        for i in range(n):
            # 1 + i*1e-12 is exactly representable-ish in f64, collapses to 1 in f32
            x[i] = 1.0 + ti.cast(i, ti.f64) * 1e-12 + ti.sqrt(ti.cast(i, ti.f64))

    @ti.kernel
    def total():
        for i in range(n):
            s[None] += x[i]  # f64 atomic add

    fill()
    total()
    got = x.to_numpy()
    ref = 1.0 + np.arange(n, dtype=np.float64) * 1e-12 + np.sqrt(np.arange(n, dtype=np.float64))
    err = float(np.max(np.abs(got - ref)))
    print(f"f64 kernel: dtype={got.dtype} max|err|={err:.3e} sum={s[None]!r} ref_sum={ref.sum()!r}")
    ok = err < 1e-12 and abs(s[None] - ref.sum()) < 1e-9
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
