"""Object footprints per class: an upright cylinder of ``radius_m`` standing on the floor, up to
``height_m`` (a cone frustum when ``top_radius_m`` differs: the radius at ``height_m``). For a person the
top circle is the shoulders, whose width sets the box's; the base sets its bottom edge.

CLASSES.json: ``{"person": {"radius_m": 0.25, "height_m": 1.75}, "cone": {"radius_m": 0.18, "height_m":
0.7, "top_radius_m": 0.03}, …}`` with class names as in the detections; unknown keys are ignored.
Classes not listed get :data:`DEFAULT_FOOTPRINT`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError
from ..fileio import read_json


@dataclass(frozen=True)
class Footprint:
    radius_m: float
    height_m: float
    top_radius_m: float | None = None  # a cone frustum (traffic cone) when smaller than radius_m

    @property
    def top_radius(self) -> float:
        return self.radius_m if self.top_radius_m is None else self.top_radius_m


DEFAULT_FOOTPRINTS = {
    # Feet and hips 0.34 m across at the floor, shoulders 0.44 m wide at 1.5 m: the base sets the box's
    # bottom, the shoulders its width.
    "person": Footprint(0.17, 1.50, 0.22),
    "pedestrian": Footprint(0.17, 1.50, 0.22),
    # A 70 cm cone on its 36 cm base plate, 5 cm across at the top.
    "traffic cone": Footprint(0.18, 0.70, 0.025),
    "traffic_cone": Footprint(0.18, 0.70, 0.025),
    "cone": Footprint(0.18, 0.70, 0.025),
    "chair": Footprint(0.25, 0.90),
    "suitcase": Footprint(0.20, 0.65),
}
DEFAULT_FOOTPRINT = Footprint(0.20, 1.00)


class Footprints:
    """Class name -> Footprint, defaults for people and traffic cones, overridable from CLASSES.json."""

    def __init__(self, table: dict[str, Footprint] | None = None):
        self.table = {**DEFAULT_FOOTPRINTS, **(table or {})}

    def __getitem__(self, cls: str) -> Footprint:
        return self.table.get(cls) or self.table.get(cls.lower()) or DEFAULT_FOOTPRINT

    def to_dict(self) -> dict:
        return {
            k: {"radius_m": v.radius_m, "height_m": v.height_m, "top_radius_m": v.top_radius}
            for k, v in self.table.items()
        }


def read_classes(path) -> Footprints:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: classes file does not exist")
    data = read_json(path, "classes file")
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected an object of class name -> {{radius_m, height_m}}")
    table = {}
    for name, spec in data.items():
        if not isinstance(spec, dict):
            continue  # a note or comment entry
        try:
            r = float(spec.get("radius_m", DEFAULT_FOOTPRINT.radius_m))
            h = float(spec.get("height_m", DEFAULT_FOOTPRINT.height_m))
            top = spec.get("top_radius_m")
            top = None if top is None else float(top)
        except (TypeError, ValueError):
            raise InputError(
                f"{path}: class {name!r}: radius_m, height_m and top_radius_m must be numbers (metres)"
            ) from None
        if r < 0 or h <= 0 or (top is not None and top < 0):
            raise InputError(f"{path}: class {name!r}: radii must be >= 0 and height_m > 0")
        table[str(name)] = Footprint(r, h, top)
    return Footprints(table)
