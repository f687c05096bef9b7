"""Designs as data: validated YAML files describing a 3-DOF planar parallel manipulator.

A design is three legs and three platform points. A leg is

* ``RPR``: a fixed pivot ``A``; the actuated input is the leg length ``rho``;
* ``PRR``: an actuated slider at ``origin + rho * direction`` on a fixed guide line, a passive
  revolute there, a link of fixed length ``link``, a passive revolute at the platform point.

Both are "a circle constraint": the platform point ``B_i`` lies on a circle of centre
``a_i(rho_i)`` and radius ``r_i(rho_i)`` (RPR: ``a = A``, ``r = rho``; PRR:
``a = origin + rho u``, ``r = link``). Everything downstream works from that one form.

A *family* file declares ``parameter: {name, value, range}``; any number in ``legs`` or
``platform`` may then be an expression of that name (``"1.5 * link"``). Unknown keys and bad values
are refused with the field named, as for omniform's scenarios.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
import sympy as sp
from pydantic import (AfterValidator, BaseModel, ConfigDict, Field, StrictFloat, StrictInt, StrictStr,
                      ValidationError, field_validator, model_validator)

from omniform.files import FileError, check_file, parse_yaml, read_text
from omniform.scenarios.expr import MAX_MAGNITUDE, evaluate_exact

from .cache import LABELS, design_key

__all__ = ["Design", "DesignError", "exact_number", "builtin_designs", "load_design", "design_from_dict", "MAX_DESIGN_BYTES",
           "MAX_PARAM_DEGREE", "MAX_DIMENSION_BITS", "shown"]

#: Largest design file read, bytes (a design is a few hundred bytes).
MAX_DESIGN_BYTES = 1 << 20
#: Largest degree in the family parameter of the numerator and the denominator of a dimension
#: (a rational function of the parameter): bounds the symbolic derivations of a family.
MAX_PARAM_DEGREE = 4
#: Largest numerator or denominator, in bits, of a dimension as an exact rational: the exact
#: elimination's cost grows with it (``1e-300`` is the rational ``10^-300``, 997 bits).
MAX_DIMENSION_BITS = 128


def _finite_bounded(v):
    try:
        f = float(v)
    except OverflowError:
        f = float("inf")
    if not np.isfinite(f) or abs(f) > MAX_MAGNITUDE:
        raise ValueError(f"must be a finite number of magnitude at most {MAX_MAGNITUDE:g}")
    return v


#: A dimension as written in a design file: a number, or an expression of the restricted grammar
#: of :func:`omniform.scenarios.expr.evaluate_exact` (never evaluated as code).
Number = Union[StrictInt, StrictFloat, StrictStr]
#: A plain number of a design file (no expression, no boolean), finite and bounded.
Real = Annotated[Union[StrictInt, StrictFloat], AfterValidator(_finite_bounded)]
#: A line of text of a design file (a name): no control characters.
Name = Annotated[StrictStr, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f]*$")]


def exact_number(e):
    """``sympy.nsimplify(e)``, skipped when ``e`` is already a rational or a complex number with
    rational parts (which ``nsimplify`` returns unchanged, at about a millisecond a call)."""
    e = sp.sympify(e)
    if e.is_Rational:
        return e
    parts = e.as_coefficients_dict()
    if set(parts) <= {sp.S.One, sp.I} and all(v.is_Rational for v in parts.values()):
        return e
    return sp.nsimplify(e)


def shown(text, limit: int = 80) -> str:
    """``repr`` of a name or path from the user, shortened to ``limit`` characters."""
    r = repr(str(text) if isinstance(text, Path) else text)
    return r if len(r) <= limit else r[: limit - 4] + "..." + r[-1]


class DesignError(ValueError):
    """A design that cannot be loaded; the message names the offending field."""


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class RPRLeg(_Model):
    type: Literal["RPR"]
    pivot: tuple[Number, Number] = Field(description="fixed pivot A_i in the base frame")


class PRRLeg(_Model):
    type: Literal["PRR"]
    origin: tuple[Number, Number] = Field(description="point C_i of the guide line (slider at rho = 0)")
    direction: tuple[Number, Number] = Field(description="guide direction u_i (normalised on load)")
    link: Number = Field(description="length L_i of the link between slider and platform point")


class RRRLeg(_Model):
    type: Literal["RRR"]
    pivot: tuple[Number, Number] = Field(description="fixed pivot A_i of the actuated revolute joint")
    crank: Number = Field(description="length l_i of the actuated crank (A_i to the passive revolute)")
    link: Number = Field(description="length L_i of the link from the crank's end to the platform point")


Leg = Annotated[Union[RPRLeg, PRRLeg, RRRLeg], Field(discriminator="type")]


class Parameter(_Model):
    name: StrictStr = Field(pattern=r"^[A-Za-z][A-Za-z_0-9]{0,31}$")
    value: Real
    range: tuple[Real, Real]

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v):
        import keyword

        if keyword.iskeyword(v) or v in ("pi", "e", "sqrt"):
            raise ValueError(f"{v!r} is reserved (a Python keyword or a name of the expression grammar)")
        return v

    @model_validator(mode="after")
    def _ordered(self):
        lo, hi = self.range
        if not lo < hi:
            raise ValueError(f"range must be increasing, got {self.range}")
        if not lo <= self.value <= hi:
            raise ValueError(f"value {self.value} outside range {self.range}")
        return self


class Examples(_Model):
    rho: Optional[tuple[Real, Real, Real]] = None
    rho1: Optional[Real] = None


class DesignFile(_Model):
    name: Name
    description: StrictStr = Field("", max_length=20000)
    provenance: StrictStr = Field(max_length=2000,
                                  description="where the numbers come from (recalled, reconstruction, ...)")
    parameter: Optional[Parameter] = None
    legs: tuple[Leg, Leg, Leg]
    platform: tuple[tuple[Number, Number], tuple[Number, Number], tuple[Number, Number]]
    examples: Examples = Examples()
    rho1_range: tuple[Real, Real] = Field(
        (0.1, 10.0), description="default rho1 interval of `cuspidal range` (input units)"
    )

    @field_validator("rho1_range")
    @classmethod
    def _range(cls, v):
        if not v[0] < v[1]:
            raise ValueError(f"rho1_range must be increasing, got {v}")
        return v


@dataclass(frozen=True, eq=False)
class Design:
    """A validated design with its dimensions as exact sympy numbers and as floats.

    A plain immutable value: nothing derived is stored on it (see :mod:`cuspidal.cache`). Two
    designs are equal when they have the same content key (:attr:`key`) and the same labels
    (``name``, ``description``, ``provenance``, ``source``); the hash is the key's.

    Attributes
    ----------
    kinds : tuple of str
        ``"RPR"``, ``"PRR"`` or ``"RRR"`` per leg.
    base : ndarray, shape (3, 2)
        RPR or RRR pivot ``A_i``, or PRR guide origin ``C_i``.
    u : ndarray, shape (3, 2)
        PRR guide direction (unit); zero for the other legs.
    link : ndarray, shape (3,)
        PRR or RRR link length ``L_i``; zero for RPR legs.
    crank : ndarray, shape (3,)
        RRR crank length ``l_i`` (the input is the crank's angle, radians); zero for the other legs.
    b : ndarray, shape (3, 2)
        Platform points in the platform frame.
    sym : dict
        The same dimensions as sympy expressions of the family parameter ``param_symbol``
        (exact rationals for plain designs), used by the symbolic elimination.
    """

    name: str
    description: str
    provenance: str
    kinds: tuple[str, str, str]
    base: np.ndarray
    u: np.ndarray
    link: np.ndarray
    b: np.ndarray
    sym: dict = field(repr=False)
    crank: np.ndarray = None
    param_name: Optional[str] = None
    param_value: float = 0.0
    param_range: Optional[tuple[float, float]] = None
    example_rho: Optional[tuple[float, float, float]] = None
    example_rho1: Optional[float] = None
    rho1_range: tuple[float, float] = (0.1, 10.0)
    source: str = ""

    @property
    def key(self) -> str:
        """The content key (:func:`cuspidal.cache.design_key`): everything that defines the
        manipulator, the labels aside; the key under which its derived data are cached."""
        return design_key(self)

    def __eq__(self, other):
        if not isinstance(other, Design):
            return NotImplemented
        return design_key(self) == design_key(other) and all(getattr(self, f) == getattr(other, f) for f in LABELS)

    def __hash__(self):
        return hash(design_key(self))

    @property
    def param_symbol(self) -> sp.Symbol:
        return sp.Symbol(self.param_name or "_p", real=True)

    @property
    def is_prr(self) -> np.ndarray:
        return np.array([k == "PRR" for k in self.kinds])

    @property
    def is_rrr(self) -> np.ndarray:
        return np.array([k == "RRR" for k in self.kinds])

    @property
    def angle_inputs(self) -> np.ndarray:
        """Which inputs are angles (RRR cranks, radians) rather than lengths."""
        return self.is_rrr

    @property
    def size(self) -> float:
        """The design's length scale: the largest coordinate or link length (input units).
        Tolerances and bounds on inputs are relative to it."""
        crank = np.max(np.abs(self.crank)) if self.crank is not None else 0.0
        return float(max(np.max(np.abs(self.base)), np.max(np.abs(self.b)), np.max(np.abs(self.link)), crank,
                         np.max(np.ptp(self.b, axis=0))))

    def with_parameter(self, value: float) -> "Design":
        """The member of the family at ``parameter = value``."""
        if self.param_name is None:
            raise DesignError(f"design {self.name!r} is not a family (it has no parameter)")
        lo, hi = self.param_range
        if not lo <= value <= hi:
            raise DesignError(f"parameter {self.param_name}={value} outside the family range [{lo}, {hi}]")
        return _numeric(replace(self, param_value=float(value)))

    def summary(self) -> dict:
        legs = []
        for i, k in enumerate(self.kinds):
            if k == "RPR":
                legs.append({"type": k, "pivot": self.base[i].tolist()})
            elif k == "RRR":
                legs.append({"type": k, "pivot": self.base[i].tolist(), "crank": float(self.crank[i]),
                             "link": float(self.link[i])})
            else:
                legs.append({"type": k, "origin": self.base[i].tolist(), "direction": self.u[i].tolist(),
                             "link": float(self.link[i])})
        out = {"name": self.name, "provenance": self.provenance, "description": self.description,
               "legs": legs, "platform": self.b.tolist(), "rho1_range": list(self.rho1_range)}
        if self.param_name:
            out["parameter"] = {"name": self.param_name, "value": self.param_value,
                                "range": list(self.param_range)}
        if self.example_rho is not None or self.example_rho1 is not None:
            out["examples"] = {"rho": list(self.example_rho) if self.example_rho else None,
                               "rho1": self.example_rho1}
        return out


def _sympify(value, where: str, param: Optional[str], prange=None):
    """The exact value of a design field (see :data:`Number`); nothing in a file runs as code.

    A constant must be an exact rational of at most :data:`MAX_DIMENSION_BITS` bits (numerator
    and denominator) or an algebraic expression (``sqrt(2)``); an expression of the family
    parameter must be a rational function of it of degrees at most :data:`MAX_PARAM_DEGREE`,
    without a pole in the family's range (``prange``) and bounded there.
    """
    allowed = {param: sp.Symbol(param, real=True)} if param else {}
    try:
        e = evaluate_exact(value, allowed, where)
    except ValueError as exc:
        msg = str(exc)
        if "unknown name" in msg and not param:
            msg += " (the design has no parameter)"
        raise DesignError(msg) from None
    if e.is_Rational:
        if max(int(e.p).bit_length(), int(e.q).bit_length()) > MAX_DIMENSION_BITS:
            raise DesignError(f"{where}: {shown(value)} as an exact rational has more than {MAX_DIMENSION_BITS} "
                              "bits (too many significant digits, or too small a number)")
        return e
    if not e.free_symbols:
        return e
    p = allowed[param]
    num, den = sp.fraction(sp.together(e))
    try:
        pn, pd = sp.Poly(num, p), sp.Poly(den, p)
    except sp.PolynomialError:
        raise DesignError(f"{where}: {shown(value)} must be a rational function of the parameter {param!r}") from None
    if not (pn.domain.is_QQ or pn.domain.is_ZZ) or not (pd.domain.is_QQ or pd.domain.is_ZZ):
        raise DesignError(f"{where}: {shown(value)} must be a rational function of {param!r} with rational "
                          "coefficients")
    if max(pn.degree(), pd.degree()) > MAX_PARAM_DEGREE:
        raise DesignError(f"{where}: {shown(value)} has degree {max(pn.degree(), pd.degree())} in {param!r} "
                          f"(at most {MAX_PARAM_DEGREE})")
    if prange is not None:
        lo, hi = prange
        if pd.degree() > 0:
            poles = [float(r) for r in sp.real_roots(pd) if lo <= float(r) <= hi]
            if poles:
                raise DesignError(f"{where}: {shown(value)} has a pole at {param} = {poles[0]:.6g}, inside the "
                                  f"family range [{lo:g}, {hi:g}]")
        f = sp.lambdify(p, e, "math")
        for t in np.linspace(lo, hi, 9):
            v = f(float(t))
            if not np.isfinite(v) or abs(v) > MAX_MAGNITUDE:
                raise DesignError(f"{where}: {shown(value)} is {v:.3g} at {param} = {t:g} (at most "
                                  f"{MAX_MAGNITUDE:g} in magnitude over the family range)")
    return e


def _numeric(d: Design) -> Design:
    p = d.param_symbol
    sub = {p: sp.Rational(repr(float(d.param_value)))}

    def ev(e, where):
        try:
            v = complex(sp.N(e.xreplace(sub) if e.free_symbols else e, 20))
        except (TypeError, ValueError, ZeroDivisionError, OverflowError):
            v = complex(np.nan)
        if v.imag != 0 or not np.isfinite(v.real) or abs(v.real) > MAX_MAGNITUDE:
            at = f" at {d.param_name} = {d.param_value:g}" if d.param_name else ""
            raise DesignError(f"{where}: not a finite real number of magnitude at most {MAX_MAGNITUDE:g}{at}")
        return v.real

    names = {"base": lambda i, k: f"legs.{i}.{'pivot' if k == 'RPR' else 'origin'}",
             "u": lambda i, k: f"legs.{i}.direction", "b": lambda i, k: f"platform.{i}"}
    base = np.array([[ev(e, names["base"](i, d.kinds[i])) for e in row] for i, row in enumerate(d.sym["base"])])
    u = np.array([[ev(e, names["u"](i, d.kinds[i])) for e in row] for i, row in enumerate(d.sym["u"])])
    link = np.array([ev(e, f"legs.{i}.link") for i, e in enumerate(d.sym["link"])])
    crank = np.array([ev(e, f"legs.{i}.crank") for i, e in enumerate(d.sym["crank"])])
    b = np.array([[ev(e, names["b"](i, "")) for e in row] for i, row in enumerate(d.sym["b"])])
    for i, k in enumerate(d.kinds):
        if k in ("PRR", "RRR"):
            if link[i] <= 0:
                raise DesignError(f"legs.{i}.link: must be positive (a zero-length link makes the leg's map "
                                  f"degenerate), got {link[i]}")
        if k == "RRR" and crank[i] <= 0:
            raise DesignError(f"legs.{i}.crank: must be positive (a zero-length crank leaves the leg unactuated), "
                              f"got {crank[i]}")
    _check_defined(d, sub)
    return replace(d, base=base, u=u, link=link, b=b, crank=crank)


def _same_point(p, q) -> bool:
    """Exact equality of two points given as sympy expressions."""
    return all(sp.simplify(sp.expand(a - b)) == 0 for a, b in zip(p, q))


def _check_defined(d: Design, sub) -> None:
    """Refuse, with the reason, the geometries for which the problem is not defined; everything
    else the equations allow (collinear platforms or bases, pivots on a guide, ...) is analysed.

    * two platform points that coincide: two legs then act on one point and the platform's
      orientation is fixed by one leg alone (the direct kinematics is not the problem studied:
      a 2-RPR dyad and a third leg, whose cusp conditions degenerate along a whole curve);
    * two RPR legs with coincident base pivots: likewise, the two legs' constraints do not depend
      on the section's angle independently and the defining conditions share a curve component.
    """
    at = lambda e: e.xreplace(sub) if getattr(e, "free_symbols", None) else e  # noqa: E731
    b = [[at(e) for e in row] for row in d.sym["b"]]
    base = [[at(e) for e in row] for row in d.sym["base"]]
    for i in range(3):
        for j in range(i + 1, 3):
            if _same_point(b[i], b[j]):
                raise DesignError(f"platform.{i}, platform.{j}: the platform points coincide; the problem is not "
                                  "defined for a platform whose two legs act on one point (give distinct points)")
            if d.kinds[i] == d.kinds[j] == "RPR" and _same_point(base[i], base[j]):
                raise DesignError(f"legs.{i}.pivot, legs.{j}.pivot: two RPR legs share their base pivot; the problem "
                                  "is not defined for coincident pivots of one body (give distinct pivots)")



def _format_errors(err: ValidationError, source: str) -> str:
    lines = [f"invalid design {source}:"]
    for e in err.errors():
        parts = [str(p) for p in e["loc"] if str(p) not in ("RPR", "PRR", "RRR")]
        union = bool(parts) and parts[-1] in ("int", "float", "str")  # a Number: one line, not three
        if union:
            parts = parts[:-1]
        loc = ".".join(parts)
        msg = ("must be a finite number or an arithmetic expression" if union
               else "unknown key" if e["type"] == "extra_forbidden" else e["msg"].removeprefix("Value error, "))
        got = "" if e["type"] == "extra_forbidden" or isinstance(e.get("input"), dict) else f" (got {shown(e.get('input'))})"
        lines.append(f"  {loc or '(top level)'}: {msg}{got}")
    return "\n".join(dict.fromkeys(lines))


def design_from_dict(data: dict, source: str = "<dict>") -> Design:
    """Validate a mapping (the parsed YAML) and build a :class:`Design`."""
    if not isinstance(data, dict):
        raise DesignError(f"design {source} must be a mapping of fields")
    legs = data.get("legs")
    if isinstance(legs, list):  # name the leg type in errors instead of pydantic's union noise
        for i, leg in enumerate(legs):
            if isinstance(leg, dict) and leg.get("type") not in ("RPR", "PRR", "RRR"):
                raise DesignError(f"invalid design {source}:\n  legs.{i}.type: must be 'RPR', 'PRR' or 'RRR' "
                                  f"(got {shown(leg.get('type'))})")
    try:
        f = DesignFile.model_validate(data)
    except ValidationError as exc:
        raise DesignError(_format_errors(exc, source)) from None
    param = f.parameter.name if f.parameter else None
    pr = tuple(f.parameter.range) if f.parameter else None
    base, u, link, crank = [], [], [], []
    for i, leg in enumerate(f.legs):
        if leg.type == "RPR":
            base.append([_sympify(v, f"legs.{i}.pivot", param, pr) for v in leg.pivot])
            u.append([sp.Integer(0), sp.Integer(0)])
            link.append(sp.Integer(0))
            crank.append(sp.Integer(0))
        elif leg.type == "RRR":
            base.append([_sympify(v, f"legs.{i}.pivot", param, pr) for v in leg.pivot])
            u.append([sp.Integer(0), sp.Integer(0)])
            link.append(_sympify(leg.link, f"legs.{i}.link", param, pr))
            crank.append(_sympify(leg.crank, f"legs.{i}.crank", param, pr))
        else:
            crank.append(sp.Integer(0))
            base.append([_sympify(v, f"legs.{i}.origin", param, pr) for v in leg.origin])
            ux, uy = (_sympify(v, f"legs.{i}.direction", param, pr) for v in leg.direction)
            n = sp.sqrt(ux**2 + uy**2)
            if n.is_zero or (n.is_number and float(n) < 1e-12):
                raise DesignError(f"legs.{i}.direction: must be a non-zero vector")
            u.append([exact_number(ux / n), exact_number(uy / n)])
            link.append(_sympify(leg.link, f"legs.{i}.link", param, pr))
    b = [[_sympify(v, f"platform.{i}", param, pr) for v in pt] for i, pt in enumerate(f.platform)]
    d = Design(
        name=f.name, description=f.description.strip(), provenance=f.provenance,
        kinds=tuple(leg.type for leg in f.legs), base=None, u=None, link=None, b=None,
        sym={"base": base, "u": u, "link": link, "b": b, "crank": crank}, param_name=param,
        param_value=f.parameter.value if f.parameter else 0.0,
        param_range=tuple(f.parameter.range) if f.parameter else None,
        example_rho=f.examples.rho, example_rho1=f.examples.rho1, rho1_range=tuple(f.rho1_range),
        source=source,
    )
    return _numeric(d)


def _builtin_dir() -> Path:
    return Path(str(resources.files("cuspidal") / "designs"))


def builtin_designs() -> dict[str, Path]:
    """Shipped designs by name."""
    return {p.stem: p for p in sorted(_builtin_dir().glob("*.yaml"))}


def load_design(name_or_path: str) -> Design:
    """Load a design by built-in name or path; ``NAME@VALUE`` picks a member of a family.

    A path is read through :mod:`omniform.files` (regular files only, at most
    :data:`MAX_DESIGN_BYTES`, UTF-8; YAML without anchors, aliases or duplicate keys, of bounded
    depth).

    Raises
    ------
    DesignError
        Unknown name, unreadable file, invalid YAML or invalid fields (one line per field).
    """
    if isinstance(name_or_path, Path):
        name_or_path = str(name_or_path)
    if not isinstance(name_or_path, str):
        raise DesignError(f"a design is a built-in name or a path, got {type(name_or_path).__name__}")
    if "\x00" in name_or_path:
        raise DesignError(f"design {shown(name_or_path)}: a name or path cannot contain NUL characters")
    spec, value = name_or_path, None
    if "@" in name_or_path:
        spec, raw = name_or_path.rsplit("@", 1)
        try:
            value = float(raw)
        except ValueError:
            raise DesignError(f"{shown(name_or_path)}: the family value after '@' must be a number, "
                              f"got {shown(raw)}") from None
        if not np.isfinite(value):
            raise DesignError(f"{shown(name_or_path)}: the family value after '@' must be finite, got {raw!r}")
    builtin = builtin_designs()
    if spec in builtin:
        path = builtin[spec]
    else:
        if len(spec.encode(errors="replace")) > 4096 or any(len(part.encode(errors="replace")) > 255
                                                           for part in Path(spec).parts):
            raise DesignError(f"design {shown(spec)}: the name is too long for a path "
                              f"(and not a built-in name: {', '.join(builtin)})")
        try:
            exists = os.path.lexists(spec)
        except (OSError, ValueError):
            exists = False
        if not exists:
            raise DesignError(f"no design {shown(spec)}: not a built-in name ({', '.join(builtin)}) nor a file")
        try:
            path = check_file(spec, "design", MAX_DESIGN_BYTES)
        except FileError as exc:
            raise DesignError(str(exc)) from None
    try:
        data = parse_yaml(read_text(path, "design", MAX_DESIGN_BYTES), f"design {path}")
    except FileError as exc:
        raise DesignError(str(exc)) from None
    d = design_from_dict(data, str(path))
    return d.with_parameter(value) if value is not None else d
