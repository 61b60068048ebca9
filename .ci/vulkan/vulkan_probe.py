"""Check that Taichi really runs on Vulkan (lavapipe here) and whether f64 works.

    /work/venv/bin/python .ci/vulkan/vulkan_probe.py            # full probe
    /work/venv/bin/python .ci/vulkan/vulkan_probe.py caps       # print device caps only

Taichi 1.7.4's Python bindings expose no getter for device capabilities
(`prog.get_device_caps()` returns an opaque DeviceCapabilityConfig, and
`prog.get_graphics_device()` cannot be converted to Python), so the caps are
read through Taichi's own C API (libtaichi_c_api.so, shipped in the wheel) by
taichi_school.engine.devices, in a subprocess so the second Taichi runtime never
shares a process with `import taichi`.
"""

from __future__ import annotations

import json
import sys

from taichi_school.engine.devices import vulkan_capabilities, vulkan_has_float64


def main() -> int:
    caps = vulkan_capabilities()  # cached: one query of the device
    if sys.argv[1:] == ["caps"]:
        print("CAPS " + json.dumps(caps))
        return 0

    print("C-API caps:", caps)
    print("spirv_has_float64:", vulkan_has_float64())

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
