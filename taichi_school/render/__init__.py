"""Pictures: an offscreen Taichi rasteriser of arrows coloured by heading (no display needed).

- :mod:`.presets`: the named camera views and the grammar of camera specs (standard library
  only: the config checks ``render.camera`` with it);
- :mod:`.camera`: :class:`Camera`, parsing of camera specs, the steady movie camera;
- :mod:`.renderer`: :class:`Renderer`, which draws a state into an RGB image;
- :mod:`.annotate`: the heading colour sphere, labels and text;
- :mod:`.media`: PNG files written atomically and MP4 movies;
- :mod:`.rerender` and :mod:`.figure`: pictures of finished runs (``taichi-school render``
  and ``taichi-school figure``); they read run folders through :mod:`taichi_school.analysis.rundata`.

This package may import :mod:`taichi_school.engine` (backend, geometry), the kernels and,
in ``rerender``/``figure`` only, the run-folder readers. It never imports the run loop.
Importing it imports no Taichi and no Pillow (the config imports :mod:`.presets`).
"""
from .annotate import colour_sphere, format_label, heading_colour
from .camera import Camera, SteadyCamera, parse_camera, parse_size
from .media import MovieWriter, next_movie_path, write_png_atomic
from .presets import CAMERA_PRESETS, DEFAULT_CAMERA
from .renderer import Renderer

__all__ = ["Camera", "CAMERA_PRESETS", "DEFAULT_CAMERA", "SteadyCamera", "parse_camera", "parse_size",
           "Renderer", "heading_colour", "colour_sphere", "format_label", "MovieWriter",
           "next_movie_path", "write_png_atomic"]
