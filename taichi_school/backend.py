from .engine.backend import ARCHES, PRECISIONS  # noqa: F401  TEMPORARY shim until config stops importing it
