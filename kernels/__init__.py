"""Taichi kernels of taichi-school, installed as ``taichi_school.kernels``.

Kernels are pure: every field comes in as a ``ti.template()`` argument, no
module-level fields exist and nothing here calls ``ti.init``.
"""
