"""What a :class:`~taichi_school.render.renderer.Renderer` draws: the picture's settings
(:class:`RenderSettings`) and the arrows' (:class:`ArrowSettings`), frozen and checked when
made, and :func:`merge_settings`, which builds both from the Renderer's keywords.

A ``None`` field is derived from the others when a Renderer is made (``resolved``); lengths
are in world units (r_e), sizes in output pixels, colours RGB in [0, 1].
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

from ..errors import UsageError
from .annotate import DEFAULT_SATURATION
from .camera import Camera

#: Default arrow length: 2/3, one body length in simulation units.
DEFAULT_ARROW_LENGTH = 2.0 / 3.0
#: Rasterisation strategies (:mod:`taichi_school.kernels.raster`'s ATOMIC, BANDS, SCAN).
STRATEGIES = ("atomic", "bands", "scan")


def _colour(value) -> tuple[float, ...]:
    return tuple(float(c) for c in value)


@dataclass(frozen=True)
class RenderSettings:
    """The picture: its size, overlays, colours, default camera and rasteriser.

    Parameters
    ----------
    width, height : int, optional
        Output pixels (at least 16 each).
    supersample : int, optional
        1..4: the picture is drawn at ``supersample`` x its size and box-filtered down.
    legend : bool, optional
        Draw the colour-sphere inset (bottom right).
    legend_size : int or None, optional
        The inset's side in pixels; None or 0: 0.24 of the shorter side, at least 56.
    box : bool, optional
        Outline the periodic cell around the cluster.
    axes : bool, optional
        Draw x, y, z axes on the legend (nothing is drawn without ``legend``).
    background : (3,) floats, optional
        RGB in [0, 1].
    box_colour : (3,) floats, optional
        RGB of the cell outline, in [0, 1].
    font_size : int or None, optional
        Label height in pixels; None or 0: ``height / 40``, at least 10.
    camera : Camera or None, optional
        The default camera (None: ``Camera()``); its None target/distance are fitted to
        every frame.
    key_bits : {64, 32} or None, optional
        Width of the depth key; None: 64 on CPU/CUDA, 32 elsewhere (fewer depth bits for
        large N).
    strategy : {"bands", "atomic", "scan"} or None, optional
        How fragments are resolved. ``"bands"`` (the CPU default): primitives binned by
        row bands, plain stores; ``"atomic"`` (the CUDA default): ``atomic_min`` per
        fragment; ``"scan"`` (the default elsewhere, e.g. Vulkan): a thread per few rows
        scans every primitive, no atomics (lavapipe miscompiles atomics in divergent
        loops). All give the same picture (32-bit keys but for rare depth ties); the
        defaults suit each device, other values are for tests.

    Raises
    ------
    UsageError
        A size under 16x16, ``supersample`` outside 1..4, a background that is not 3
        numbers in [0, 1], or an unknown ``key_bits`` or ``strategy``.
    """
    width: int = 1280
    height: int = 720
    supersample: int = 1
    legend: bool = True
    legend_size: int | None = None
    box: bool = False
    axes: bool = True
    background: tuple[float, float, float] = (0.6, 0.6, 0.6)
    box_colour: tuple[float, float, float] = (0.4, 0.4, 0.45)
    font_size: int | None = None
    camera: Camera | None = None
    key_bits: int | None = None
    strategy: str | None = None

    def __post_init__(self):
        width, height, supersample = int(self.width), int(self.height), int(self.supersample)
        if width < 16 or height < 16:
            raise UsageError(f"picture size {width}x{height} is too small (at least 16x16)")
        if not 1 <= supersample <= 4:
            raise UsageError(f"supersample = {supersample} must be 1..4")
        background = _colour(self.background)
        if len(background) != 3 or not all(0.0 <= c <= 1.0 for c in background):
            raise UsageError(f"background {self.background} must be 3 numbers in [0, 1]")
        if self.key_bits is not None and self.key_bits not in (32, 64):
            raise UsageError(f"key_bits = {self.key_bits} must be 32 or 64")
        if self.strategy is not None and self.strategy not in STRATEGIES:
            raise UsageError(f"strategy = {self.strategy!r} must be one of {', '.join(STRATEGIES)}")
        normal = dict(width=width, height=height, supersample=supersample, legend=bool(self.legend),
                      box=bool(self.box), axes=bool(self.axes), background=background,
                      box_colour=_colour(self.box_colour))
        for name, value in normal.items():  # (a frozen dataclass sets its own fields this way)
            object.__setattr__(self, name, value)

    def resolved(self, key_bits: int, strategy: str) -> RenderSettings:
        """These settings with every None filled in.

        Parameters
        ----------
        key_bits : int
            The device's depth-key width, used where ``self.key_bits`` is None.
        strategy : str
            The device's strategy, used where ``self.strategy`` is None.

        Returns
        -------
        RenderSettings
            ``legend_size`` and ``font_size`` in pixels, ``camera``, ``key_bits`` and
            ``strategy`` all set.
        """
        width, height = self.width, self.height
        return replace(
            self, legend_size=int(self.legend_size or max(56, round(0.24 * min(width, height)))),
            font_size=int(self.font_size or max(10, round(height / 40))),
            camera=self.camera or Camera(),
            key_bits=key_bits if self.key_bits is None else self.key_bits,
            strategy=strategy if self.strategy is None else self.strategy)


@dataclass(frozen=True)
class ArrowSettings:
    """How each agent's arrow looks (lengths in world units, r_e).

    Parameters
    ----------
    arrow_length : float, optional
        Arrow length, centred on the agent (positive).
    arrow_width : float or None, optional
        Shaft width; None: 0.11 of ``arrow_length``.
    head_width : float or None, optional
        Head width; None: 0.32 of ``arrow_length``.
    head_fraction : float, optional
        The head's share of the length.
    min_width_px : float, optional
        The least shaft width, in output pixels (far arrows stay visible).
    depth_shading : float, optional
        How much darker the farthest arrow is than the nearest (0 = none).
    outline : float, optional
        Darkening of arrow silhouettes (0 = none).
    saturation : float, optional
        The chroma of the heading colour sphere.

    Raises
    ------
    UsageError
        ``arrow_length`` not positive.
    """
    arrow_length: float = DEFAULT_ARROW_LENGTH
    arrow_width: float | None = None
    head_width: float | None = None
    head_fraction: float = 0.38
    min_width_px: float = 1.2
    depth_shading: float = 0.25
    outline: float = 0.5
    saturation: float = DEFAULT_SATURATION

    def __post_init__(self):
        if not self.arrow_length > 0:
            raise UsageError(f"arrow_length = {self.arrow_length} must be positive")
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                object.__setattr__(self, f.name, float(value))

    def resolved(self) -> ArrowSettings:
        """These settings with ``arrow_width`` and ``head_width`` set.

        Returns
        -------
        ArrowSettings
            A copy whose None widths are derived from ``arrow_length`` [r_e].
        """
        length = self.arrow_length
        return replace(
            self, arrow_width=0.11 * length if self.arrow_width is None else self.arrow_width,
            head_width=0.32 * length if self.head_width is None else self.head_width)


_RENDER_FIELDS = frozenset(f.name for f in fields(RenderSettings))
_ARROW_FIELDS = frozenset(f.name for f in fields(ArrowSettings))


def merge_settings(settings: RenderSettings | None, arrows: ArrowSettings | None,
                   keywords: dict, banded: bool | None = None) -> tuple[RenderSettings, ArrowSettings]:
    """``settings`` and ``arrows`` (None: the defaults) with the fields named in ``keywords``
    replaced.

    Parameters
    ----------
    settings : RenderSettings or None
    arrows : ArrowSettings or None
    keywords : dict
        Field names of either class and their values.
    banded : bool or None, optional
        Short for ``strategy="bands"`` (True) or ``"atomic"`` (False).

    Returns
    -------
    (RenderSettings, ArrowSettings)

    Raises
    ------
    TypeError
        A keyword that names no field (as for a misspelt argument).
    UsageError
        A bad value, or ``banded`` contradicting the strategy.
    """
    unknown = sorted(set(keywords) - _RENDER_FIELDS - _ARROW_FIELDS)
    if unknown:
        raise TypeError(f"Renderer() got an unexpected keyword argument {unknown[0]!r}")
    settings = replace(settings or RenderSettings(),
                       **{k: v for k, v in keywords.items() if k in _RENDER_FIELDS})
    arrows = replace(arrows or ArrowSettings(), **{k: v for k, v in keywords.items() if k in _ARROW_FIELDS})
    if banded is not None:
        implied = "bands" if banded else "atomic"
        if settings.strategy is not None and settings.strategy != implied:
            raise UsageError(f"banded = {banded} contradicts strategy = {settings.strategy!r}")
        settings = replace(settings, strategy=implied)
    return settings, arrows
