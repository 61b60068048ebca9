"""Pictures: an offscreen Taichi rasteriser of arrows coloured by heading (no display needed).

- :mod:`.camera`: :class:`Camera`, parsing of camera specs (their grammar and the named
  views are plain data in :mod:`taichi_school.cameras`), the steady movie camera;
- :mod:`.renderer`: :class:`Renderer`, which draws a state into an RGB image, with its
  settings (:class:`RenderSettings`, :class:`ArrowSettings`) from :mod:`.settings`;
- :mod:`.annotate`: the heading colour sphere, labels and text;
- :mod:`.media`: PNG files written atomically and MP4 movies;
- :mod:`.rerender` and :mod:`.figure`: pictures of finished runs (``taichi-school render``
  and ``taichi-school figure``); they read run folders through :mod:`taichi_school.analysis.rundata`
  and :mod:`taichi_school.runfolder`.

This package may import :mod:`taichi_school.engine` (backend, geometry), the kernels,
:mod:`taichi_school.cameras` and, in ``rerender``/``figure`` only, the run-folder readers.
It never imports the run loop or the writers. Importing it imports no Taichi and no Pillow.
"""
from .annotate import colour_sphere, format_label, heading_colour
from .camera import Camera, SteadyCamera, parse_camera, parse_size
from .media import MovieWriter, next_movie_path, write_png_atomic
from ..cameras import CAMERA_PRESETS, DEFAULT_CAMERA
from .renderer import Renderer
from .settings import ArrowSettings, RenderSettings

__all__ = ["Camera", "CAMERA_PRESETS", "DEFAULT_CAMERA", "SteadyCamera", "parse_camera", "parse_size",
           "Renderer", "RenderSettings", "ArrowSettings", "heading_colour", "colour_sphere", "format_label", "MovieWriter",
           "next_movie_path", "write_png_atomic"]
