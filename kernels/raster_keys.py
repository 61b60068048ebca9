"""Depth keys of the arrow rasteriser: how a fragment is packed and kept (Taichi functions).

Every covered (sub)pixel keeps the minimum of the packed keys
``(quantised depth << id_bits) | primitive id`` of its fragments, in an integer field of
shape (2, H ss, W ss) (two halves, used by alternate frames). The minimum of a set does
not depend on the order of the updates, so the keys are the same bytes for any thread
count or schedule; equal depths go to the lower primitive id. Keys are 64-bit
(``raster.wide``) or 32-bit (fewer depth bits); the empty key is the largest value.

How the fragments of a frame reach the keys is the rasterisation strategy
(``raster.strategy``, compile-time):

* :data:`ATOMIC` (CUDA): each thread draws its primitives with ``atomic_min``;
* :data:`BANDS` (CPUs): the primitives are binned by bands of rows and one thread draws
  each band with plain compare-and-store (no atomics, cache-local);
* :data:`SCAN` (Vulkan, Metal, OpenGL): one thread per few rows scans every primitive and
  draws the rows of it that it owns, with plain compare-and-store: no atomics at all.
  Mesa's software Vulkan device (lavapipe) miscompiles an atomic executed inside a loop
  while only some SIMD lanes are active, which left the ``ATOMIC`` strategy drawing no
  arrows there.

``raster`` is the renderer's :class:`~taichi_school.kernels.raster.Raster` (fields and
compile-time switches); ``frame`` the frame's ``FrameView`` (``raster.py``).
"""
import taichi as ti

#: Rasterisation strategies (``raster.strategy``, see the module).
ATOMIC, BANDS, SCAN = 0, 1, 2

#: Empty-pixel keys (the largest value of the key type).
EMPTY_I64 = (1 << 63) - 1
EMPTY_I32 = (1 << 31) - 1


@ti.func
def empty_key(wide: ti.template()):
    """The key of a pixel no fragment covers: i64 where ``wide``, else i32."""
    if ti.static(wide):
        return ti.i64(EMPTY_I64)
    else:
        return ti.i32(EMPTY_I32)


@ti.func
def store_fragment(raster: ti.template(), frame: ti.template(), x: ti.i32, y: ti.i32, qf: ti.f32, pid: ti.i32):
    """Keep the smaller of key pixel (y, x)'s key in half ``frame.half`` and this fragment's
    packed (depth ``qf``, quantised, in [0, frame.depth_levels]; primitive ``pid``).

    With the ``ATOMIC`` strategy many threads may write the pixel (``atomic_min``); with the
    others the calling thread owns the pixel's rows (a plain store).
    """
    q = ti.cast(qf, ti.i32)
    if ti.static(raster.wide):
        keep_min(raster, frame.half, x, y, (ti.cast(q, ti.i64) << ti.cast(frame.id_bits, ti.i64))
                 | ti.cast(pid, ti.i64))
    else:
        keep_min(raster, frame.half, x, y, (q << frame.id_bits) | pid)


@ti.func
def keep_min(raster: ti.template(), half: ti.i32, x: ti.i32, y: ti.i32, k):
    """key[half, y, x] = min(key[half, y, x], k)."""
    if k < raster.key[half, y, x]:  # a plain load first: occluded fragments skip the write
        if ti.static(raster.strategy == ATOMIC):
            ti.atomic_min(raster.key[half, y, x], k)
        else:
            raster.key[half, y, x] = k
