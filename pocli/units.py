"""Units: parsing a declared unit or a column-name suffix into an SI factor.

In a column-name suffix an underscore between units means "per": ``x_mm`` is in
mm, ``v_mm_s`` in mm/s, ``k_N_mm`` in N/mm; a torque is written without one
(``tau_Nm``, ``tau_Nmm``). A declared unit uses ``/`` and ``*`` (``"mm/s"``,
``"N*m"``); ``Nm`` and ``N.m`` are accepted too.
"""

from __future__ import annotations

from dataclasses import dataclass

from pocli.errors import UsageError

__all__ = ["UNITS", "Unit", "parse_unit", "split_suffix"]


@dataclass(frozen=True)
class Unit:
    """A unit: its SI name, the factor to SI, and the quantity it measures."""

    name: str
    si: str
    factor: float
    quantity: str


def _u(name: str, si: str, factor: float, quantity: str) -> Unit:
    return Unit(name, si, factor, quantity)


_DEG = 3.141592653589793 / 180.0

UNITS: dict[str, Unit] = {
    u.name: u
    for u in [
        _u("m", "m", 1.0, "length"),
        _u("cm", "m", 1e-2, "length"),
        _u("mm", "m", 1e-3, "length"),
        _u("um", "m", 1e-6, "length"),
        _u("m/s", "m/s", 1.0, "velocity"),
        _u("cm/s", "m/s", 1e-2, "velocity"),
        _u("mm/s", "m/s", 1e-3, "velocity"),
        _u("um/s", "m/s", 1e-6, "velocity"),
        _u("N", "N", 1.0, "force"),
        _u("mN", "N", 1e-3, "force"),
        _u("kN", "N", 1e3, "force"),
        _u("N*m", "N*m", 1.0, "torque"),
        _u("N*mm", "N*m", 1e-3, "torque"),
        _u("mN*m", "N*m", 1e-3, "torque"),
        _u("rad", "rad", 1.0, "angle"),
        _u("deg", "rad", _DEG, "angle"),
        _u("rad/s", "rad/s", 1.0, "angular_velocity"),
        _u("deg/s", "rad/s", _DEG, "angular_velocity"),
        _u("rpm", "rad/s", 2 * 3.141592653589793 / 60.0, "angular_velocity"),
        _u("N/m", "N/m", 1.0, "stiffness"),
        _u("N/mm", "N/m", 1e3, "stiffness"),
        _u("kN/m", "N/m", 1e3, "stiffness"),
        _u("N*s/m", "N*s/m", 1.0, "damping"),
        _u("J", "J", 1.0, "energy"),
        _u("W", "W", 1.0, "power"),
        _u("s", "s", 1.0, "time"),
        _u("ms", "s", 1e-3, "time"),
        _u("us", "s", 1e-6, "time"),
        _u("ns", "s", 1e-9, "time"),
    ]
}

_ALIASES = {
    "Nm": "N*m",
    "N.m": "N*m",
    "Nmm": "N*mm",
    "N.mm": "N*mm",
    "mNm": "mN*m",
    "mps": "m/s",
    "mmps": "mm/s",
    "Ns/m": "N*s/m",
    "μm": "um",
    "sec": "s",
}

# Column-name suffixes, longest first so that "mm_s" wins over "s".
_SUFFIXES: dict[str, str] = {}
for _name in UNITS:
    _SUFFIXES[_name.replace("/", "_").replace("*", "")] = _name
for _alias, _name in _ALIASES.items():
    if "." not in _alias and "/" not in _alias and "μ" not in _alias:
        _SUFFIXES.setdefault(_alias, _name)
# "N_s_m" would be ambiguous with "N/s/m"; damping is written Ns_m.
_SUFFIXES["Ns_m"] = "N*s/m"
_SUFFIXES.pop("Ns/m", None)
_SUFFIX_ORDER = sorted(_SUFFIXES, key=len, reverse=True)


def parse_unit(text: str, where: str = "") -> Unit:
    """The :class:`Unit` for a declared unit string such as ``"mm/s"``."""
    key = text.strip()
    key = _ALIASES.get(key, key)
    unit = UNITS.get(key)
    if unit is None:
        known = ", ".join(UNITS)
        place = f"{where}: " if where else ""
        raise UsageError(f"{place}unknown unit {text!r}; known units: {known}")
    return unit


def split_suffix(column: str) -> tuple[str, Unit | None]:
    """Split a column name into its stem and the unit its suffix names, if any.

    ``"x_mm"`` -> ``("x", mm)``; ``"v_mm_s"`` -> ``("v", mm/s)``; ``"force"``
    -> ``("force", None)``. A suffix counts only after an underscore.
    """
    for suffix in _SUFFIX_ORDER:
        tail = "_" + suffix
        if column.endswith(tail) and len(column) > len(tail):
            return column[: -len(tail)], UNITS[_SUFFIXES[suffix]]
    return column, None
