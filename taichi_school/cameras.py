"""The named camera views and the grammar of camera specs, as plain data.

A leaf of the package: it imports only the standard library, so the config checks
``render.camera`` with it without loading the renderer (no Taichi, no Pillow);
:mod:`taichi_school.render.camera` builds
:class:`~taichi_school.render.camera.Camera` objects from what
:func:`camera_settings` returns.

Adding a view is one entry in :data:`CAMERA_PRESETS`: the ``--camera`` help of
``taichi-school render`` and ``figure``, the error messages, the config check
of ``render.camera`` and the tests all read the table.

A camera spec is one of

- a string of comma-separated items (``"top"``, ``"top,orthographic"``,
  ``"azimuth=30,elevation=10"``), or a list of such strings (``--camera``
  given several times); an item is a preset name, a projection name
  (:data:`PROJECTIONS`) or ``KEY=VALUE``, applied left to right;
- a mapping (``render.camera`` in a config), e.g. ``{preset: top, distance: 30}``
  or ``{azimuth: -30, elevation: 10}``: its ``preset`` first, then the other keys;
- None or empty: the ``default`` view.

Keys (:data:`CAMERA_KEYS`, with the short forms of :data:`KEY_ALIASES`):
``preset``; ``azimuth`` and ``elevation`` in degrees; ``projection``
(perspective or orthographic); ``distance`` (eye to target, in r_e; fixes the
zoom, else it is fitted to the cluster); ``fov`` (vertical field of view in
degrees, in (0, 179)).
"""
import math

#: Named views: azimuth (degrees around +z from +x to the eye) and elevation
#: (degrees of the eye above the xy plane). ``default`` is also the view of a
#: bare :class:`~taichi_school.render.camera.Camera`.
CAMERA_PRESETS = {
    "default": {"azimuth": -60.0, "elevation": 25.0},  # from the front left, a little above
    "top": {"azimuth": -90.0, "elevation": 90.0},      # looking down: +x right, +y up
    "side": {"azimuth": -90.0, "elevation": 0.0},      # along +y: +x right, +z up
    "front": {"azimuth": 0.0, "elevation": 0.0},       # along -x: +y right, +z up
}
#: The preset a run uses when ``render.camera`` is not given.
DEFAULT_CAMERA = "default"

#: Projection names (and their short forms) -> the projection.
PROJECTIONS = {"perspective": "perspective", "persp": "perspective",
               "orthographic": "orthographic", "ortho": "orthographic"}
#: The keys of a camera spec, in the order messages list them.
CAMERA_KEYS = ("preset", "azimuth", "elevation", "projection", "distance", "fov")
#: Key names (and their short forms) -> the key.
KEY_ALIASES = {**{key: key for key in CAMERA_KEYS}, "az": "azimuth", "el": "elevation",
               "elev": "elevation", "proj": "projection", "dist": "distance"}
#: Field of view limits (degrees, exclusive).
FOV_RANGE = (0.0, 179.0)


class CameraSpecError(ValueError):
    """A bad camera spec; the message is ``"<item>: <reason>"``.

    Parameters
    ----------
    item : str, dict or object
        The offending part of the spec, as given (kept as ``item``).
    reason : str
        Why it is refused, naming what is allowed (kept as ``reason``).
    """

    def __init__(self, item, reason: str):
        self.item = item
        self.reason = reason
        super().__init__(f"{item!r}: {reason}")


def preset_names() -> str:
    """The names of the presets, for messages and help texts.

    Returns
    -------
    str
        The keys of :data:`CAMERA_PRESETS`, comma-separated: ``"default, top, side, front"``.
    """
    return ", ".join(CAMERA_PRESETS)


def describe_camera_specs() -> str:
    """What a camera spec may hold, for errors and help texts.

    Returns
    -------
    str
        One sentence naming the presets, the projections and the ``KEY=VALUE`` keys.
    """
    return (f"a preset ({preset_names()}), a projection (perspective, orthographic) or "
            f"KEY=VALUE with KEY one of {', '.join(CAMERA_KEYS[1:])}")


def _setting(item, key, value) -> dict:
    """The Camera keyword arguments of one ``key``/``value`` pair (``item`` names it in errors)."""
    name = KEY_ALIASES.get(str(key).strip().lower())
    if name is None:
        raise CameraSpecError(item, f"unknown key {key!r} ({', '.join(CAMERA_KEYS)})")
    if name == "preset":
        preset = str(value).strip().lower() if isinstance(value, str) else None
        if preset not in CAMERA_PRESETS:
            raise CameraSpecError(item, f"preset must be one of {preset_names()}")
        return dict(CAMERA_PRESETS[preset])
    if name == "projection":
        projection = PROJECTIONS.get(str(value).strip().lower()) if isinstance(value, str) else None
        if projection is None:
            raise CameraSpecError(item, "projection must be perspective or orthographic")
        return {name: projection}
    try:
        if isinstance(value, bool):
            raise TypeError
        number = float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError):
        raise CameraSpecError(item, f"{name} must be a number") from None
    if not math.isfinite(number):
        raise CameraSpecError(item, f"{name} must be a finite number")
    if name == "distance" and not number > 0:
        raise CameraSpecError(item, "distance must be a finite number > 0")
    if name == "fov" and not FOV_RANGE[0] < number < FOV_RANGE[1]:
        raise CameraSpecError(item, f"fov must be in ({FOV_RANGE[0]:g}, {FOV_RANGE[1]:g}) degrees")
    return {name: number}


def _item_setting(item: str) -> dict:
    """The Camera keyword arguments of one string item: a preset, a projection or KEY=VALUE."""
    key, sep, value = item.partition("=")
    if sep:
        return _setting(item, key, value)
    word = key.strip().lower()
    if word in CAMERA_PRESETS:
        return dict(CAMERA_PRESETS[word])
    if word in PROJECTIONS:
        return {"projection": PROJECTIONS[word]}
    raise CameraSpecError(item, f"not {describe_camera_specs()}")


def camera_settings(spec) -> dict:
    """The Camera keyword arguments that a camera spec sets.

    Parameters
    ----------
    spec : str, list of str, dict or None
        A camera spec (see the module docstring): comma-separated items, a list of such
        strings, a mapping of :data:`CAMERA_KEYS` (or their :data:`KEY_ALIASES`), or None.

    Returns
    -------
    dict
        Any of ``projection`` (str), ``azimuth`` and ``elevation`` (degrees), ``distance``
        (r_e) and ``fov`` (degrees), as floats; empty for None or an empty spec.

    Raises
    ------
    CameraSpecError
        Naming the offending item and why.
    """
    settings: dict = {}
    if spec is None:
        return settings
    if isinstance(spec, dict):
        items = sorted(spec.items(), key=lambda kv: KEY_ALIASES.get(str(kv[0]).lower()) != "preset")
        for key, value in items:
            settings.update(_setting({key: value}, key, value))
        return settings
    for part in [spec] if isinstance(spec, str) else list(spec):
        if not isinstance(part, str):
            raise CameraSpecError(part, f"must be a string: {describe_camera_specs()}")
        for item in (x.strip() for x in part.split(",")):
            if item:
                settings.update(_item_setting(item))
    return settings


def check_run_camera(value):
    """The ``render.camera`` of a config, checked and normalised.

    Parameters
    ----------
    value : str or dict
        A preset name, or a mapping of :data:`CAMERA_KEYS` (or their :data:`KEY_ALIASES`).

    Returns
    -------
    str or dict
        A preset name stays a (lower-case) name; a mapping gets full key names, numbers as
        floats and full projection names, and a mapping of a preset alone becomes that name
        (``{preset: top}`` -> ``"top"``, ``{}`` -> ``"default"``).

    Raises
    ------
    ValueError
        One line naming what is allowed; the config check makes it a line of its ConfigError.
    """
    allowed = (f"must be a camera preset ({preset_names()}) or a mapping of "
               f"{', '.join(CAMERA_KEYS)}")
    if isinstance(value, str):
        name = value.strip().lower()
        if name not in CAMERA_PRESETS:
            raise ValueError(allowed)
        return name
    if not isinstance(value, dict):
        raise ValueError(allowed)
    try:
        camera_settings(value)
    except CameraSpecError as exc:
        raise ValueError(f"{exc.reason}; {allowed}") from None
    out: dict = {}
    for key, item in value.items():
        name = KEY_ALIASES[str(key).strip().lower()]
        if name == "preset":
            out[name] = item.strip().lower()
        elif name == "projection":
            out[name] = PROJECTIONS[item.strip().lower()]
        else:
            out[name] = float(item)
    if set(out) <= {"preset"}:
        return out.get("preset", DEFAULT_CAMERA)
    return out
