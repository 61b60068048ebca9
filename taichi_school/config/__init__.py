"""Run configuration: one YAML file describes a run, validated with pydantic v2.

- :mod:`.schema`: :class:`RunConfig` and its sections (the keys, their types and
  constraints, the checks that tie keys together), written in the value types
  of :mod:`.fields`.
- :mod:`.messages`: every mistake as one line naming the dotted key, the bad
  value and what is allowed, collected in one :class:`ConfigError`
  (:mod:`taichi_school.errors`)::

      model.N_u = 0: must be an integer >= 1 and <= 16 (the compiled maximum)
      model.foo: unknown key; allowed keys: N, N_u, lambda, zeta, ...

- :mod:`.load`: YAML files, shipped configs, ``--set`` overrides, :func:`load_config`.
- :mod:`.ensemble`: per-replica control parameters, grids and replica seeds.

This package imports neither Taichi nor anything that does, so reading and
checking a config is cheap.
"""
from .load import list_shipped_configs, load_config, shipped_config_text, with_overrides
from .messages import ConfigError
from .schema import (DEFAULT_T_END, MAX_INTERACTION_CAPACITY, AnalysisConfig, BackendConfig, BoxConfig,
                     EnsembleConfig, InitialConfig, IntegratorConfig, ModelConfig, OutputConfig,
                     RenderConfig, RunConfig)

__all__ = [
    "ConfigError", "load_config", "with_overrides", "list_shipped_configs", "shipped_config_text",
    "RunConfig", "ModelConfig", "BoxConfig", "IntegratorConfig", "InitialConfig",
    "EnsembleConfig", "BackendConfig", "OutputConfig", "RenderConfig", "AnalysisConfig",
    "MAX_INTERACTION_CAPACITY", "DEFAULT_T_END",
]
