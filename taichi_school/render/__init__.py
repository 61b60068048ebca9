"""Pictures: an offscreen Taichi rasteriser of arrows coloured by heading (no display needed).

- :mod:`.camera`: :class:`Camera`, the named presets, parsing of camera specs, the steady movie camera;
- :mod:`.renderer`: :class:`Renderer`, which draws a state into an RGB image;
- :mod:`.annotate`: the heading colour sphere, labels and text;
- :mod:`.media`: PNG files written atomically and MP4 movies;
- :mod:`.rerender` and :mod:`.figure`: pictures of finished runs (``taichi-school render``
  and ``taichi-school figure``); they read run folders through :mod:`taichi_school.analysis.rundata`.

This package may import :mod:`taichi_school.engine` (backend, geometry), the kernels and,
in ``rerender``/``figure`` only, the run-folder readers. It never imports the run loop.
"""
from .annotate import colour_sphere, format_label, heading_colour
from .camera import CAMERA_PRESETS, Camera, SteadyCamera, parse_camera, parse_size
from .media import MovieWriter, next_movie_path, write_png_atomic
from .renderer import Renderer

__all__ = ["Camera", "CAMERA_PRESETS", "SteadyCamera", "parse_camera", "parse_size", "Renderer",
           "heading_colour", "colour_sphere", "format_label", "MovieWriter", "next_movie_path",
           "write_png_atomic"]
