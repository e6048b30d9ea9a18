"""FMI variable types: how the master reads, writes, converts, couples and records each one.

One registry (``value_type``) for FMI 2.0 (Real, Integer, Boolean, String, Enumeration) and
FMI 3.0 (Float64, Float32, Int8 .. UInt64, Boolean, String, Enumeration; Binary and Clock are
known but refused). Each ``ValueType`` names the FMI get/set functions of its values
(``fmi2Get<function>`` / ``fmi3Get<function>``: an FMI 2.0 Enumeration uses the Integer
functions, an FMI 3.0 one the Int64 functions), the ctypes element of its value buffers, its
family (what a connection may join) and its integer range.

Values inside the master: floats for the Real family, ints for the integer families, 0/1 for
Booleans, str for Strings. Every value of a type whose ``exact_in_float`` is true is a float64
exactly, so the master keeps those in float arrays; Int64, UInt64 and String values are kept
as Python objects (``needs_objects``).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol

from ..errors import ConfigurationError


class Family(Enum):
    """What a value is, whatever its width: the SSP connector type of an FMI type."""

    REAL = "Real"
    INTEGER = "Integer"
    BOOLEAN = "Boolean"
    STRING = "String"
    ENUMERATION = "Enumeration"
    BINARY = "Binary"
    CLOCK = "Clock"


#: The printf format of a Real CSV field: 17 significant digits, which give the float back exactly.
REAL_CSV = "%.17g"


@dataclass(frozen=True)
class ValueType:
    """One FMI variable type (``name`` as the model description spells it)."""

    name: str
    family: Family
    function: str  #: suffix of the FMI get/set functions
    ctype: Any  #: ctypes element of a value buffer
    bounds: tuple[int, int] | None = None  #: the range of an integer type
    float_bits: int = 0  #: significand bits of a float type (53: Float64)
    supported: bool = True

    def __str__(self) -> str:
        return self.name

    @property
    def exact_in_float(self) -> bool:
        """Whether every value is exactly a float64 (the master may keep it in a float array)."""
        if self.family is Family.STRING:
            return False
        return self.bounds is None or (-2**53 <= self.bounds[0] and self.bounds[1] <= 2**53)

    def to_c(self, value: Any) -> Any:
        """A master value as the ctypes buffer takes it."""
        family = self.family
        if family is Family.REAL:
            return float(value)
        if family is Family.STRING:
            return str(value).encode("utf-8")
        if family is Family.BOOLEAN:
            return bool(value) if self.ctype is ctypes.c_bool else int(bool(value))
        return int(value)

    def from_c(self, value: Any) -> Any:
        """A value read from a ctypes buffer as the master keeps it."""
        if self.family is Family.STRING:
            return (value or b"").decode("utf-8", "replace")
        if self.family is Family.BOOLEAN:
            return int(bool(value))
        return value

    def csv(self, value: Any) -> str:
        """The CSV field: floats to 17 digits, integers as integers, Booleans 0/1, Strings
        always quoted with inner quotes doubled (RFC 4180)."""
        family = self.family
        if family is Family.REAL:
            return REAL_CSV % value
        if family is Family.STRING:
            return '"' + str(value).replace('"', '""') + '"'
        return str(int(value))

    def parse(self, value: Any, what: str) -> Any:
        """A parameter or start value (text from the command line or a file, or already typed)
        as the master keeps it; ConfigurationError naming ``what`` if it is not one."""
        family = self.family
        if family is Family.STRING:
            return str(value)
        if family is Family.BOOLEAN:
            text = str(value).strip().lower() if not isinstance(value, (bool, int, float)) else value
            if text in ("true", "1", 1, True):
                return 1
            if text in ("false", "0", 0, False):
                return 0
            raise ConfigurationError(f"{what} = {value!r} is not a Boolean (true, false, 1 or 0)")
        number = parse_number(value, what) if isinstance(value, str) else value
        if isinstance(number, bool) or not isinstance(number, (int, float)):
            raise ConfigurationError(f"{what} = {value!r} is not a number")
        if isinstance(number, float) and not math.isfinite(number):
            raise ConfigurationError(f"{what} = {value!r} is not a finite number")
        if family is Family.REAL:
            return number
        if int(number) != number:
            raise ConfigurationError(f"{what} = {value!r} must be an integer")
        number = int(number)
        if self.bounds is not None and not self.bounds[0] <= number <= self.bounds[1]:
            raise ConfigurationError(f"{what} = {value!r} is out of the range of {self.name} "
                                     f"({self.bounds[0]} .. {self.bounds[1]})")
        return number


def parse_number(text: str, what: str) -> float | int:
    """A finite int or float from text (ConfigurationError naming ``what``)."""
    try:
        value: float | int = int(text)
    except ValueError:
        try:
            value = float(text)
        except ValueError:
            raise ConfigurationError(f"{what} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConfigurationError(f"{what} = {text!r} is not a finite number")
    return value


def _int(bits: int, signed: bool) -> tuple[int, int]:
    return (-2**(bits - 1), 2**(bits - 1) - 1) if signed else (0, 2**bits - 1)


_FMI2 = {t.name: t for t in (
    ValueType("Real", Family.REAL, "Real", ctypes.c_double, float_bits=53),
    ValueType("Integer", Family.INTEGER, "Integer", ctypes.c_int, _int(32, True)),
    ValueType("Boolean", Family.BOOLEAN, "Boolean", ctypes.c_int),
    ValueType("String", Family.STRING, "String", ctypes.c_char_p),
    ValueType("Enumeration", Family.ENUMERATION, "Integer", ctypes.c_int, _int(32, True)),
)}

_FMI3 = {t.name: t for t in (
    ValueType("Float64", Family.REAL, "Float64", ctypes.c_double, float_bits=53),
    ValueType("Float32", Family.REAL, "Float32", ctypes.c_float, float_bits=24),
    *(ValueType(f"{'' if signed else 'U'}Int{bits}", Family.INTEGER, f"{'' if signed else 'U'}Int{bits}",
                getattr(ctypes, f"c_{'' if signed else 'u'}int{bits}"), _int(bits, signed))
      for bits in (8, 16, 32, 64) for signed in (True, False)),
    ValueType("Boolean", Family.BOOLEAN, "Boolean", ctypes.c_bool),
    ValueType("String", Family.STRING, "String", ctypes.c_char_p),
    ValueType("Enumeration", Family.ENUMERATION, "Int64", ctypes.c_int64, _int(64, True)),
    ValueType("Binary", Family.BINARY, "Binary", None, supported=False),
    ValueType("Clock", Family.CLOCK, "Clock", None, supported=False),
)}

#: The Real of a mock or of the master's own numbers.
REAL = _FMI2["Real"]


def value_type(name: str, fmi_version: str = "2.0") -> ValueType:
    """The type ``name`` of an FMI ``fmi_version`` model description (ConfigurationError if unknown)."""
    table = _FMI3 if fmi_version.startswith("3") else _FMI2
    found = table.get(name)
    if found is None:
        raise ConfigurationError(f"variable type {name!r} is not an FMI {fmi_version} type")
    return found


def needs_objects(types: list[ValueType]) -> bool:
    """Whether values of these types need an object array (some are not exactly floats)."""
    return not all(t.exact_in_float for t in types)


def _covers(target: ValueType, source: ValueType) -> bool:
    """Whether every value of ``source`` is a value of ``target`` of the same family."""
    if target.family is Family.REAL:
        return target.float_bits >= source.float_bits
    if target.bounds is None or source.bounds is None:
        return target.bounds is source.bounds
    return target.bounds[0] <= source.bounds[0] and source.bounds[1] <= target.bounds[1]


#: Families whose values a connection may widen to Real (SSP type conversion).
WIDENS_TO_REAL = (Family.INTEGER, Family.ENUMERATION, Family.BOOLEAN)


def connection_problem(source: ValueType, target: ValueType) -> str | None:
    """Why a connection from a ``source`` output to a ``target`` input is refused, or None.

    Allowed: the same family with no value lost (Float32 -> Float64, Int32 -> Int64 or
    Integer, ...), and Integer, Enumeration or Boolean to Real (widening).
    """
    for t in (source, target):
        if not t.supported:
            return f"{t.name} variables are not supported"
    if source.family is target.family:
        if _covers(target, source):
            return None
        return f"{source.name} does not fit into {target.name} (values would be lost)"
    if target.family is Family.REAL and source.family in WIDENS_TO_REAL:
        return None
    return (f"{source.name} cannot be connected to {target.name} (a connection joins equal types, "
            "or Integer, Enumeration or Boolean to Real)")


class Typed(Protocol):
    """A variable as far as a connection cares: name, type and array shape (``()``: a scalar)."""

    name: str
    type: ValueType
    shape: tuple[int, ...]


def connect_problem(source: Typed, target: Typed, factor: float = 1.0, offset: float = 0.0) -> str | None:
    """Why a connection from output ``source`` to input ``target`` is refused, or None
    (types: ``variable_types.connection_problem``; arrays of one shape; a linear
    transformation only into a Real input)."""
    problem = connection_problem(source.type, target.type)
    if problem:
        return problem
    if source.shape != target.shape:
        def shape(v: Typed) -> str:
            return f"an array of shape {'x'.join(map(str, v.shape))}" if v.shape else "a scalar"
        return f"{source.name} is {shape(source)} and {target.name} {shape(target)}: the shapes must agree"
    if (factor, offset) != (1.0, 0.0) and target.type.family is not Family.REAL:
        return f"a linear transformation (factor, offset) needs a Real input, and {target.name} is {target.type}"
    return None
