"""Physical parameters of the flexible hypersonic flight vehicle model.

The model is the curve-fit model (CFM) of Parker et al. 2007 as used by
Dong et al. 2021, Eq. (1)-(2). Internal units are the paper's: ft, slug,
lbf, s, rad; quantities "per ft" (mass, inertia, area) are per unit span.

Every default value carries a provenance, one of

``literature``
    taken from a published source (named in :data:`PROVENANCE`);
``calibrated``
    computed by hfvctl from a published number that the seed gives only
    indirectly (the flexible forcing coefficients reproduce the paper's
    Table 1 static deflections, see :func:`hfvctl.model.trim.calibrate_flexible_forcing`);
``assumed``
    not given anywhere we could find; chosen by hfvctl and documented.

Examples
--------
>>> from hfvctl.model.params import HFVParams
>>> p = HFVParams()
>>> p.m, p.provenance("m")[0]
(300.0, 'literature')
>>> p2 = p.replace(m=310.0)
>>> p2.m
310.0
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from hfvctl._io import atomic_write_text

__all__ = ["HFVParams", "PROVENANCE", "load_params", "save_params"]

_CFM = "Parker et al. 2007 curve-fit model (CFM), as used by public implementations"
_PARKER = "Parker et al. 2007"


@dataclass(frozen=True)
class HFVParams:
    """Parameters of the flexible HFV longitudinal model (SPEC section 2).

    All fields are floats except ``beta`` (a tuple of 8 floats). Units are
    given per field; "/ft" means per unit span.
    """

    m: float = 300.0
    """Vehicle mass [slug/ft]."""
    Iyy: float = 5.0e5
    """Pitch moment of inertia [slug·ft²/ft]."""
    g: float = 32.174
    """Gravitational acceleration [ft/s²]."""
    S: float = 17.0
    """Reference area [ft²/ft]."""
    cbar: float = 17.0
    """Mean aerodynamic chord [ft]."""
    z_T: float = 8.36
    """Thrust moment arm [ft]."""
    rho0: float = 6.7429e-5
    """Air density at the nominal altitude ``h0`` [slug/ft³]."""
    h0: float = 85000.0
    """Nominal altitude of the density model [ft]."""
    hs: float = 21358.8
    """Density scale height, 1/hs is the decay rate [ft]."""
    CL_a: float = 4.6773
    """Lift coefficient, α term [1/rad]."""
    CL_de: float = 0.76224
    """Lift coefficient, δe term [1/rad]."""
    CL_0: float = -0.018714
    """Lift coefficient, constant term [-]."""
    CD_a2: float = 5.8224
    """Drag coefficient, α² term [1/rad²]."""
    CD_a: float = -0.045315
    """Drag coefficient, α term [1/rad]."""
    CD_de2: float = 0.81993
    """Drag coefficient, δe² term [1/rad²]."""
    CD_de: float = 2.7699e-4
    """Drag coefficient, δe term [1/rad]."""
    CD_0: float = 0.010131
    """Drag coefficient, constant term [-]."""
    CM_a2: float = 6.2926
    """Pitching-moment coefficient, α² term [1/rad²]."""
    CM_a: float = 2.1335
    """Pitching-moment coefficient, α term [1/rad]."""
    CM_0: float = 0.18979
    """Pitching-moment coefficient, constant term [-]."""
    c_e: float = -1.2897
    """Pitching-moment coefficient of δe [1/rad]."""
    beta: tuple[float, ...] = (
        -3.7693e5, -3.7225e4, 2.6814e4, -1.7277e4,
        3.5542e4, -2.4216e3, 6.3785e3, -100.90,
    )
    """Thrust fit β1…β8: T = (β1Φ+β2)α³ + (β3Φ+β4)α² + (β5Φ+β6)α + (β7Φ+β8)
    [lbf/ft per rad^k, k the power of α]."""
    zeta1: float = 0.02
    """Damping ratio of flexible mode 1 [-]."""
    zeta2: float = 0.02
    """Damping ratio of flexible mode 2 [-]."""
    omega1: float = 21.6
    """Natural frequency of flexible mode 1 [rad/s]."""
    omega2: float = 50.5
    """Natural frequency of flexible mode 2 [rad/s]."""
    psi1: float = 0.0
    """Inertial coupling of mode 1 with pitch [slug^0.5·ft]."""
    psi2: float = 0.0
    """Inertial coupling of mode 2 with pitch [slug^0.5·ft]."""
    N1_a2: float = 0.0
    """Generalised force N1, α² term [lbf/ft per unit η per rad²]."""
    N1_a: float = 15754.234694205907
    """Generalised force N1, α term [lbf/ft per unit η per rad]."""
    N1_0: float = 0.0
    """Generalised force N1, constant term [lbf/ft per unit η]."""
    N2_a2: float = 0.0
    """Generalised force N2, α² term [lbf/ft per unit η per rad²]."""
    N2_a: float = 70728.6954417052
    """Generalised force N2, α term [lbf/ft per unit η per rad]."""
    N2_de: float = 0.0
    """Generalised force N2, δe term [lbf/ft per unit η per rad]."""
    N2_0: float = 0.0
    """Generalised force N2, constant term [lbf/ft per unit η]."""
    source: str = field(default="hfvctl defaults (SPEC section 2)", compare=False)
    """Free-text note on where this parameter set comes from."""

    def __post_init__(self) -> None:
        beta = tuple(float(b) for b in self.beta)
        if len(beta) != 8:
            raise ValueError(f"beta must have 8 entries, got {len(beta)}")
        object.__setattr__(self, "beta", beta)
        for f in fields(self):
            if f.name in ("beta", "source"):
                continue
            value = getattr(self, f.name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(
                    f"HFVParams.{f.name} must be a number, got {value!r}"
                ) from None
            object.__setattr__(self, f.name, value)
        for name in self.numeric_names():
            value = getattr(self, name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"HFVParams.{name} must be finite, got {value!r}")
        for name in ("m", "Iyy", "S", "cbar", "rho0", "hs", "omega1", "omega2", "g"):
            if getattr(self, name) <= 0.0:
                raise ValueError(
                    f"HFVParams.{name} must be positive, got {getattr(self, name)!r}"
                )
        for name in ("zeta1", "zeta2"):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"HFVParams.{name} must be non-negative, got {getattr(self, name)!r}"
                )

    @classmethod
    def numeric_names(cls) -> tuple[str, ...]:
        """Names of the numeric fields, in declaration order."""
        return tuple(f.name for f in fields(cls) if f.name != "source")

    def replace(self, **changes: Any) -> HFVParams:
        """Return a copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown HFVParams field(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def provenance(self, name: str) -> tuple[str, str]:
        """Return ``(kind, source)`` of a field's *default* value.

        ``kind`` is ``literature``, ``calibrated`` or ``assumed``.
        """
        if name not in PROVENANCE:
            raise ValueError(f"unknown HFVParams field {name!r}")
        return PROVENANCE[name]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields (``beta`` as a list)."""
        d = {name: getattr(self, name) for name in self.numeric_names()}
        d["beta"] = list(self.beta)
        d["source"] = self.source
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HFVParams:
        """Build from a dict; missing fields keep their defaults."""
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown HFVParams field(s): {', '.join(sorted(unknown))}")
        return cls(**data)


_CALIB = (
    "calibrated: N_i^α = ω_i² η_i*/α* so that trim at 7700 ft/s, 85000 ft "
    "reproduces the paper's Table 1 η1 = 0.97, η2 = 0.7967"
)
_NOT_GIVEN = "assumed: not given in the seed, no public source found; default off"

#: Provenance of every default value: ``{field: (kind, source)}``.
PROVENANCE: dict[str, tuple[str, str]] = {
    **{n: ("literature", _CFM) for n in (
        "m", "Iyy", "S", "cbar", "z_T", "rho0", "h0", "hs", "CL_a", "CL_de", "CL_0",
        "CD_a2", "CD_a", "CD_de2", "CD_de", "CD_0", "CM_a2", "CM_a", "CM_0", "c_e",
        "beta")},
    "g": ("literature", "standard gravity, 32.174 ft/s²"),
    **{n: ("literature", _PARKER) for n in ("zeta1", "zeta2", "omega1", "omega2")},
    "psi1": ("assumed", _NOT_GIVEN),
    "psi2": ("assumed", _NOT_GIVEN),
    "N1_a": ("calibrated", _CALIB),
    "N2_a": ("calibrated", _CALIB),
    **{n: ("assumed", _NOT_GIVEN.replace("default off", "default zero"))
       for n in ("N1_a2", "N1_0", "N2_a2", "N2_de", "N2_0")},
    "source": ("assumed", "free text"),
}


def load_params(path: str | os.PathLike[str]) -> HFVParams:
    """Load a parameter set from a ``.toml`` or ``.json`` file.

    The file holds a flat table of field names; missing fields keep the
    defaults. A TOML file may put them under a ``[hfv]`` table.
    """
    from hfvctl import _toml
    from hfvctl._io import read_text

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise ValueError(f"parameter file must end in .toml or .json, got {path.name!r}")
    text = read_text(path, "parameter file")
    try:
        if suffix == ".toml":
            data = _toml.loads(text, str(path))
            data = data.get("hfv", data)
        else:
            data = json.loads(text)
        return HFVParams.from_dict(data)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON: {exc}") from None
    except ValueError as exc:  # the file's values: say which file
        raise ValueError(exc if str(path) in str(exc) else f"{path}: {exc}") from None


def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)  # JSON strings are valid TOML basic strings
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(float(value))


def save_params(params: HFVParams, path: str | os.PathLike[str]) -> Path:
    """Write a parameter set to ``.toml`` or ``.json`` (atomically)."""
    path = Path(path)
    d = params.to_dict()
    suffix = path.suffix.lower()
    if suffix == ".toml":
        text = "".join(f"{k} = {_toml_value(v)}\n" for k, v in d.items())
    elif suffix == ".json":
        text = json.dumps(d, indent=2) + "\n"
    else:
        raise ValueError(f"parameter file must end in .toml or .json, got {path.name!r}")
    atomic_write_text(path, text)
    return path
