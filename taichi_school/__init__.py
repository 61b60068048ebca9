"""taichi-school: the 3D fish-school model of Ito & Uchida on Taichi kernels.

S. Ito and N. Uchida, "Emergence of a giant rotating cluster of fish in three
dimensions by local interactions", J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892; and S. Ito and N. Uchida, "Effect of gravitational field on
collective motion of fish", EPL.

Importing the package does not import Taichi: :class:`Simulation` (and with
it Taichi) is loaded on first use, so the CLI's config commands and error
paths stay fast and print no Taichi banner. The config functions are loaded on
first use too, so that ``python -m taichi_school`` installs its signal handlers
before any slow import.
"""
import os as _os


# Installed, ``taichi_school.kernels`` and ``taichi_school.configs`` are mapped
# from the top-level ``kernels/`` and ``configs/`` of the source tree. When this
# package is imported straight from a checkout (its folder on sys.path, e.g.
# ``python -c`` in the repository root), let those names resolve there too.
_source_root = _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__)))
if (not _os.path.isdir(_os.path.join(__path__[0], "kernels"))
        and _os.path.isfile(_os.path.join(_source_root, "kernels", "step.py"))):
    __path__.append(_source_root)

# Taichi prints a banner on stdout at import; our outputs (CLI tables, JSON) must stay clean.
_os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")

from .version import __version__  # noqa: E402

__all__ = ["load_config", "RunConfig", "ConfigError", "Simulation", "__version__"]


def __getattr__(name):
    if name in ("load_config", "RunConfig", "ConfigError"):
        from . import config
        return getattr(config, name)
    if name == "Simulation":
        from .engine.simulation import Simulation
        return Simulation
    raise AttributeError(f"module 'taichi_school' has no attribute {name!r}")
