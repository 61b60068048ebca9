"""taichi-school: the 3D fish-school model of Ito & Uchida on Taichi kernels.

S. Ito and N. Uchida, "Emergence of a giant rotating cluster of fish in three
dimensions by local interactions", J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892; and S. Ito and N. Uchida, "Effect of gravitational field on
collective motion of fish", EPL.
"""
__version__ = "0.1.0"

from .config import load_config, RunConfig, ConfigError  # noqa: E402
from .simulation import Simulation  # noqa: E402

__all__ = ["load_config", "RunConfig", "ConfigError", "Simulation", "__version__"]
