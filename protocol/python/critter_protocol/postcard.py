"""The postcard wire format (https://postcard.jamesmunns.com/wire-format), for the critter types.

An independent implementation: unsigned integers wider than a byte are LEB128 varints, signed
ones zigzag varints, u8/i8 raw bytes, f32 little-endian IEEE 754, bool one byte, Option a 0/1
byte then the value, enums a varint variant index then the fields, fixed arrays their elements
and sequences a varint length then their elements. Each type also maps values to and from the
JSON that serde_json gives the Rust types (the golden vectors).
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import struct
from typing import Any, ClassVar

from critter_protocol.errors import EncodeError, MalformedError, NonCanonicalError, TruncatedError


class Reader:
    """A cursor over bytes; running off the end is a TruncatedError. `noncanonical` records a
    varint read in more bytes than its value needs."""

    __slots__ = ("data", "noncanonical", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0
        self.noncanonical = False

    def check_canonical(self) -> None:
        """NonCanonicalError if any varint read was longer than needed: every value has one
        encoding, the shortest, as postcard writes it."""
        if self.noncanonical:
            raise NonCanonicalError(
                "frame is not in its canonical encoding (a varint longer than its value "
                "needs): encode varints in their shortest form, as postcard does"
            )

    def byte(self) -> int:
        if self.pos >= len(self.data):
            raise TruncatedError("frame fields end early: the frame was cut off")
        b = self.data[self.pos]
        self.pos += 1
        return b

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise TruncatedError("frame fields end early: the frame was cut off")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def varint(self, max_bytes: int) -> int:
        value = 0
        for i in range(max_bytes):
            b = self.byte()
            value |= (b & 0x7F) << (7 * i)
            if b < 0x80:
                if b == 0 and i > 0:
                    # A final 0x00 after a continuation adds nothing: `80 00` for 0. Noted
                    # here and refused by `check_canonical` once the whole value has decoded,
                    # so that other errors are reported first, as the Rust decoder does.
                    self.noncanonical = True
                return value
        raise MalformedError("varint longer than its type allows")


class Type(abc.ABC):
    """A postcard type: bytes and JSON both ways. Each concrete type encodes and decodes."""

    @abc.abstractmethod
    def encode(self, value: Any, out: bytearray) -> None:
        """Append the postcard encoding of `value` to `out`."""

    @abc.abstractmethod
    def decode(self, r: Reader) -> Any:
        """Read one value from `r`."""

    def to_json(self, value: Any) -> Any:
        return value

    def from_json(self, obj: Any) -> Any:
        return obj


def _check_int(value: Any, lo: int, hi: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise EncodeError(f"{name} needs an int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise EncodeError(f"{value} is out of range for {name} [{lo}, {hi}]")
    return value


class Unsigned(Type):
    def __init__(self, bits: int) -> None:
        self.bits = bits
        self.max = (1 << bits) - 1
        self.max_bytes = (bits + 6) // 7
        self.name = f"u{bits}"

    def encode(self, value: Any, out: bytearray) -> None:
        v = _check_int(value, 0, self.max, self.name)
        if self.bits == 8:
            out.append(v)
            return
        while v >= 0x80:
            out.append((v & 0x7F) | 0x80)
            v >>= 7
        out.append(v)

    def decode(self, r: Reader) -> int:
        if self.bits == 8:
            return r.byte()
        v = r.varint(self.max_bytes)
        if v > self.max:
            raise MalformedError(f"varint {v} exceeds {self.name}")
        return v

    def from_json(self, obj: Any) -> int:
        return _check_int(obj, 0, self.max, self.name)


class Signed(Type):
    def __init__(self, bits: int) -> None:
        self.bits = bits
        self.min = -(1 << (bits - 1))
        self.max = (1 << (bits - 1)) - 1
        self.unsigned = Unsigned(bits)
        self.name = f"i{bits}"

    def encode(self, value: Any, out: bytearray) -> None:
        v = _check_int(value, self.min, self.max, self.name)
        if self.bits == 8:
            out.append(v & 0xFF)
            return
        self.unsigned.encode(((v << 1) ^ (v >> (self.bits - 1))) & self.unsigned.max, out)

    def decode(self, r: Reader) -> int:
        if self.bits == 8:
            b = r.byte()
            return b - 256 if b >= 128 else b
        z = self.unsigned.decode(r)
        return (z >> 1) ^ -(z & 1)

    def from_json(self, obj: Any) -> int:
        return _check_int(obj, self.min, self.max, self.name)


U8, U16, U32, U64 = Unsigned(8), Unsigned(16), Unsigned(32), Unsigned(64)
I8, I16, I32 = Signed(8), Signed(16), Signed(32)

_F32 = struct.Struct("<f")


def round_f32(value: float) -> float:
    """The float as f32 holds it."""
    try:
        return _F32.unpack(_F32.pack(value))[0]
    except (OverflowError, struct.error, TypeError) as e:
        raise EncodeError(f"{value!r} does not fit an f32: {e}") from None


class NanF32(float):
    """A NaN that keeps its exact f32 bits: Python floats are doubles, and the round trip
    through a double would set the quiet bit of a signalling NaN."""

    raw: bytes

    def __new__(cls, raw: bytes) -> NanF32:
        obj = super().__new__(cls, float("nan"))
        obj.raw = bytes(raw)
        return obj


class Float32(Type):
    def encode(self, value: Any, out: bytearray) -> None:
        if isinstance(value, NanF32):
            out += value.raw
            return
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise EncodeError(f"f32 needs a float, got {type(value).__name__}")
        try:
            out += _F32.pack(value)
        except (OverflowError, struct.error) as e:
            raise EncodeError(f"{value!r} does not fit an f32: {e}") from None

    def decode(self, r: Reader) -> float:
        raw = r.take(4)
        value = _F32.unpack(raw)[0]
        return NanF32(raw) if value != value else value

    def from_json(self, obj: Any) -> float:
        return round_f32(obj)


F32 = Float32()


class Bool(Type):
    def encode(self, value: Any, out: bytearray) -> None:
        out.append(1 if value else 0)

    def decode(self, r: Reader) -> bool:
        b = r.byte()
        if b > 1:
            raise MalformedError(f"bool byte {b} is neither 0 nor 1")
        return b == 1


class FixedBytes(Type):
    """[u8; N]: N raw bytes; Python bytes; JSON a list of N ints."""

    def __init__(self, n: int) -> None:
        self.n = n

    def encode(self, value: Any, out: bytearray) -> None:
        if not isinstance(value, bytes | bytearray) or len(value) != self.n:
            raise EncodeError(f"needs exactly {self.n} bytes")
        out += value

    def decode(self, r: Reader) -> bytes:
        return bytes(r.take(self.n))

    def to_json(self, value: bytes) -> list[int]:
        return list(value)

    def from_json(self, obj: Any) -> bytes:
        return bytes(obj)


class ByteVec(Type):
    """heapless::Vec<u8, N>: varint length, raw bytes; Python bytes; JSON a list of ints."""

    def __init__(self, max_len: int) -> None:
        self.max_len = max_len

    def encode(self, value: Any, out: bytearray) -> None:
        if not isinstance(value, bytes | bytearray):
            raise EncodeError("needs bytes")
        if len(value) > self.max_len:
            raise EncodeError(f"{len(value)} bytes exceed the bound of {self.max_len}")
        U32.encode(len(value), out)
        out += value

    def decode(self, r: Reader) -> bytes:
        n = U32.decode(r)
        if n > self.max_len:
            # As heapless does: the element past the bound is read before it is refused, so
            # input that ends first is truncated rather than malformed.
            r.take(self.max_len + 1)
            raise MalformedError(f"length {n} exceeds the bound of {self.max_len}")
        return bytes(r.take(n))

    def to_json(self, value: bytes) -> list[int]:
        return list(value)

    def from_json(self, obj: Any) -> bytes:
        return bytes(obj)


class ListOf(Type):
    """heapless::Vec<T, N>: varint length, elements; Python tuple; JSON a list."""

    def __init__(self, element: Type, max_len: int) -> None:
        self.element = element
        self.max_len = max_len

    def encode(self, value: Any, out: bytearray) -> None:
        if len(value) > self.max_len:
            raise EncodeError(f"{len(value)} items exceed the bound of {self.max_len}")
        U32.encode(len(value), out)
        for v in value:
            self.element.encode(v, out)

    def decode(self, r: Reader) -> tuple:
        n = U32.decode(r)
        out = []
        for _ in range(n):
            # As heapless does: each element is read, then refused if it is past the bound.
            out.append(self.element.decode(r))
            if len(out) > self.max_len:
                raise MalformedError(f"length {n} exceeds the bound of {self.max_len}")
        return tuple(out)

    def to_json(self, value: Any) -> list:
        return [self.element.to_json(v) for v in value]

    def from_json(self, obj: Any) -> tuple:
        return tuple(self.element.from_json(v) for v in obj)


class ArrayOf(Type):
    """[T; N]: N elements, no length; Python tuple; JSON a list."""

    def __init__(self, element: Type, n: int) -> None:
        self.element = element
        self.n = n

    def encode(self, value: Any, out: bytearray) -> None:
        if len(value) != self.n:
            raise EncodeError(f"needs exactly {self.n} items, got {len(value)}")
        for v in value:
            self.element.encode(v, out)

    def decode(self, r: Reader) -> tuple:
        return tuple(self.element.decode(r) for _ in range(self.n))

    def to_json(self, value: Any) -> list:
        return [self.element.to_json(v) for v in value]

    def from_json(self, obj: Any) -> tuple:
        return tuple(self.element.from_json(v) for v in obj)


class OptionOf(Type):
    def __init__(self, inner: Type) -> None:
        self.inner = inner

    def encode(self, value: Any, out: bytearray) -> None:
        if value is None:
            out.append(0)
        else:
            out.append(1)
            self.inner.encode(value, out)

    def decode(self, r: Reader) -> Any:
        b = r.byte()
        if b == 0:
            return None
        if b == 1:
            return self.inner.decode(r)
        raise MalformedError(f"option tag {b} is neither 0 nor 1")

    def to_json(self, value: Any) -> Any:
        return None if value is None else self.inner.to_json(value)

    def from_json(self, obj: Any) -> Any:
        return None if obj is None else self.inner.from_json(obj)


class Record:
    """Base of the message dataclasses: `SCHEMA` lists (field, Type) in wire order."""

    SCHEMA: ClassVar[tuple[tuple[str, Type], ...]] = ()


def json_name(field: str) -> str:
    """The Rust field name of a Python field (`lambda_` is Rust's `lambda`)."""
    return field[:-1] if field.endswith("_") else field


class StructType(Type):
    """A Rust struct: its fields in order; Python a Record dataclass; JSON an object."""

    def __init__(self, cls: type[Record]) -> None:
        self.cls = cls

    def encode(self, value: Any, out: bytearray) -> None:
        if not isinstance(value, self.cls):
            raise EncodeError(f"needs a {self.cls.__name__}, got {type(value).__name__}")
        for name, t in self.cls.SCHEMA:
            t.encode(getattr(value, name), out)

    def decode(self, r: Reader) -> Any:
        return self.cls(**{name: t.decode(r) for name, t in self.cls.SCHEMA})

    def to_json(self, value: Any) -> dict:
        return {json_name(name): t.to_json(getattr(value, name)) for name, t in self.cls.SCHEMA}

    def from_json(self, obj: Any) -> Any:
        return self.cls(**{name: t.from_json(obj[json_name(name)]) for name, t in self.cls.SCHEMA})


class UnitEnum(Type):
    """A Rust enum without data: Python an IntEnum whose values are the variant indices."""

    def __init__(self, cls: type[enum.IntEnum]) -> None:
        self.cls = cls
        self.count = len(cls)

    def encode(self, value: Any, out: bytearray) -> None:
        if not isinstance(value, self.cls):
            raise EncodeError(f"needs a {self.cls.__name__}, got {value!r}")
        U32.encode(int(value), out)

    def decode(self, r: Reader) -> Any:
        i = r.varint(5)
        if i >= self.count:
            raise MalformedError(f"{self.cls.__name__} has no variant {i}")
        return self.cls(i)

    def to_json(self, value: Any) -> str:
        return value.name

    def from_json(self, obj: Any) -> Any:
        return self.cls[obj]


@dataclasses.dataclass(frozen=True)
class Variant:
    """One variant of a data-carrying enum.

    kind: "unit" (no fields), "struct" (named fields), "newtype" (one unnamed field, held in
    the Python class's only attribute) or "direct" (the Python value is the inner value itself).
    """

    name: str
    kind: str
    cls: type
    inner: Type | None = None


class UnionType(Type):
    """A Rust enum with data. Variant i has index i on the wire."""

    def __init__(self, name: str, variants: list[Variant]) -> None:
        self.name = name
        self.variants = variants
        self.by_name = {v.name: i for i, v in enumerate(variants)}

    def index_of(self, value: Any) -> int:
        for i, v in enumerate(self.variants):
            if isinstance(value, v.cls):
                return i
        raise EncodeError(f"{type(value).__name__} is not a {self.name}")

    def encode(self, value: Any, out: bytearray) -> None:
        i = self.index_of(value)
        U32.encode(i, out)
        v = self.variants[i]
        if v.kind == "direct":
            v.inner.encode(value, out)
        else:
            for name, t in v.cls.SCHEMA:
                t.encode(getattr(value, name), out)

    def decode(self, r: Reader) -> Any:
        i = r.varint(5)
        if i >= len(self.variants):
            raise MalformedError(f"{self.name} has no variant {i}")
        v = self.variants[i]
        if v.kind == "direct":
            return v.inner.decode(r)
        return v.cls(**{name: t.decode(r) for name, t in v.cls.SCHEMA})

    def to_json(self, value: Any) -> Any:
        v = self.variants[self.index_of(value)]
        if v.kind == "unit":
            return v.name
        if v.kind == "direct":
            return {v.name: v.inner.to_json(value)}
        if v.kind == "newtype":
            ((name, t),) = v.cls.SCHEMA
            return {v.name: t.to_json(getattr(value, name))}
        return {
            v.name: {json_name(name): t.to_json(getattr(value, name)) for name, t in v.cls.SCHEMA}
        }

    def from_json(self, obj: Any) -> Any:
        if isinstance(obj, str):
            return self.variants[self.by_name[obj]].cls()
        ((key, inner),) = obj.items()
        v = self.variants[self.by_name[key]]
        if v.kind == "direct":
            return v.inner.from_json(inner)
        if v.kind == "newtype":
            ((name, t),) = v.cls.SCHEMA
            return v.cls(**{name: t.from_json(inner)})
        return v.cls(**{name: t.from_json(inner[json_name(name)]) for name, t in v.cls.SCHEMA})
