"""validate(): reject messages that are not safe to act on.

Works for every generated type from the bindings' own metadata
(`__slots__`, `__typenames__`, `__dimensions__` and the `const` values):

- floats must be finite (no NaN, no inf);
- arrays must have the length their count field (or fixed size) says;
- integers must fit their LCM type;
- enum fields (a field `mode` with constants `MODE_*`) must hold one of them;
  bit-set fields must hold only known bits;
- a few physical limits (gains >= 0, resolution > 0, unit quaternions).

Each failure raises ValidationError naming the type, the field (with index),
the value and the limit.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from . import bglcm

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "byte": (0, 255),
}
_FLOATS = {"double", "float"}

# (type, field) -> constant-name prefix of a bit-set field.
_BITSETS = {("status_t", "faults"): "FAULT_"}

# (type, field) -> (low, high) inclusive physical limits on every element.
_LIMITS = {
    ("joint_command_t", "kp"): (0.0, math.inf),
    ("joint_command_t", "kd"): (0.0, math.inf),
    ("heightmap_t", "resolution"): (1e-6, math.inf),
    ("heightmap_t", "num_samples"): (1, 100000),
    ("operator_t", "carry_kg"): (0.0, 20.0),
}
# (type, field) of unit quaternions (w, x, y, z), checked to |norm - 1| <= 1e-3.
_QUATERNIONS = {("imu_t", "quat"), ("estimate_t", "quat_WB")}


class ValidationError(ValueError):
    """A message field is malformed; the message names the field, value and limit."""


def _enum_values(cls, field: str) -> dict[int, str] | None:
    prefix = field.upper() + "_"
    values = {
        getattr(cls, name): name
        for name in dir(cls)
        if name.startswith(prefix) and name.isupper() and isinstance(getattr(cls, name), int)
    }
    return values or None


def enum_fields(cls) -> dict[str, dict[int, str]]:
    """Field name -> {value: constant name} for every enum field of `cls`."""
    out = {}
    for field, tname in zip(cls.__slots__, cls.__typenames__):
        if tname in _INT_RANGES and (cls.__name__, field) not in _BITSETS:
            values = _enum_values(cls, field)
            if values:
                out[field] = values
    return out


def _check_scalar(tname: str, value, where: str, limit=None):
    if tname in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValidationError(f"{where} = {value!r}: expected a number")
        if not math.isfinite(value):
            raise ValidationError(f"{where} = {value!r}: must be finite (no NaN/inf)")
    elif tname in _INT_RANGES:
        lo, hi = _INT_RANGES[tname]
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValidationError(f"{where} = {value!r}: expected an integer ({tname})")
        if not lo <= value <= hi:
            raise ValidationError(f"{where} = {value!r}: outside {tname} range [{lo}, {hi}]")
    elif tname == "boolean":
        if not isinstance(value, (bool, int)) or value not in (0, 1):
            raise ValidationError(f"{where} = {value!r}: expected a boolean")
    elif tname == "string":
        if not isinstance(value, str):
            raise ValidationError(f"{where} = {value!r}: expected a string")
    if limit is not None:
        lo, hi = limit
        if not lo <= value <= hi:
            raise ValidationError(f"{where} = {value!r}: outside the limit [{lo}, {hi}]")


def _check_array(msg, tname, value, dims, where, limit):
    size = dims[0]
    expected = getattr(msg, size) if isinstance(size, str) else int(size)
    if not isinstance(value, (list, tuple)) and not hasattr(value, "__len__"):
        raise ValidationError(f"{where}: expected an array, got {value!r}")
    if len(value) != expected:
        src = f"count field {size} = {expected}" if isinstance(size, str) else f"fixed size {expected}"
        raise ValidationError(f"{where}: has {len(value)} elements, but {src}")
    for i, item in enumerate(value):
        if len(dims) > 1:
            _check_array(msg, tname, item, dims[1:], f"{where}[{i}]", limit)
        else:
            _check_scalar(tname, item, f"{where}[{i}]", limit)


_PLANS: dict[type, tuple] = {}


def _plan(cls):
    """Per-type check plan, built once: (fields, rare, quaternions).

    fields: (field, tname, dims, limit, enum) per field, what the fast path checks;
    rare: the type has a bit-set field (only the detailed path knows the bits);
    quaternions: the fields that must hold unit quaternions."""
    plan = _PLANS.get(cls)
    if plan is None:
        fields = []
        for field, tname, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
            limit = _LIMITS.get((cls.__name__, field))
            enum = None
            if dims is None and tname in _INT_RANGES and (cls.__name__, field) not in _BITSETS:
                values = _enum_values(cls, field)
                enum = frozenset(values) if values else None
            fields.append((field, tname, dims, limit, enum))
        rare = any(t == cls.__name__ for (t, _) in _BITSETS)
        quats = tuple(f for (t, f) in _QUATERNIONS if t == cls.__name__)
        plan = _PLANS[cls] = (tuple(fields), rare, quats)
    return plan


_isfinite = math.isfinite


def _floats_ok(value, n: int, limit) -> bool:
    """Fast check of a 1-D float array given as a tuple or list (what the decoders give):
    n elements, all finite (and within `limit`). The sum of the elements is finite only if
    every element is (a NaN or an inf makes it NaN or inf); a sum that overflows from finite
    elements only sends the message to the detailed path, which decides."""
    if len(value) != n:
        return False
    try:
        total = sum(value)
        if not isinstance(total, (float, int)) or not _isfinite(total):
            return False
    except (TypeError, OverflowError):  # not numbers, or an int beyond the float range
        return False
    if limit is not None and n and (min(value) < limit[0] or max(value) > limit[1]):
        return False
    return True


def _fast_ok(msg) -> bool:
    """Cheap checks of the common case; False means: run the detailed path (which decides)."""
    fields, rare, quats = _plan(type(msg))
    if rare:
        return False  # rare types: the detailed path knows the bits
    for field, tname, dims, limit, enum in fields:
        value = getattr(msg, field)
        if dims is None:
            if tname in _FLOATS:
                if type(value) is not float or not _isfinite(value):
                    if isinstance(value, bool) or not isinstance(value, (int, float)) or not _isfinite(value):
                        return False
            elif tname in _INT_RANGES:
                lo, hi = _INT_RANGES[tname]
                if type(value) is not int or not lo <= value <= hi or (enum is not None and value not in enum):
                    return False
            if limit is not None and not limit[0] <= value <= limit[1]:
                return False
            continue
        if len(dims) == 1 and tname in _FLOATS and type(value) in (tuple, list):
            d = dims[0]
            if not _floats_ok(value, getattr(msg, d) if isinstance(d, str) else int(d), limit):
                return False
            continue
        shape = tuple(getattr(msg, d) if isinstance(d, str) else int(d) for d in dims)
        if tname in _FLOATS:
            try:
                arr = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                return False
            if arr.shape != shape or not np.isfinite(arr).all():
                return False
            if limit is not None and arr.size and (arr.min() < limit[0] or arr.max() > limit[1]):
                return False
        elif len(value) != shape[0]:
            return False
        elif len(shape) > 1 or tname not in ("boolean", "string"):
            return False  # integer and nested non-float arrays: the detailed path checks ranges
        elif tname == "boolean" and not all(x in (0, 1) for x in value):
            return False
        elif tname == "string" and not all(isinstance(x, str) for x in value):
            return False
    for field in quats:
        q = getattr(msg, field)
        try:
            if abs(math.hypot(*q) - 1.0) > 1e-3:
                return False
        except TypeError:
            return False
    return True


def validate(msg) -> None:
    """Raise ValidationError if `msg` (any generated bglcm type) is malformed.

    A vectorised pass accepts the common case quickly; anything it doubts goes
    through the element-by-element pass, which names the field and index.
    """
    cls = type(msg)
    if not hasattr(cls, "__typenames__"):
        raise ValidationError(f"{msg!r} is not an LCM message")
    if _fast_ok(msg):
        return
    _validate_detailed(msg)


def _validate_detailed(msg) -> None:
    cls = type(msg)
    tname_cls = cls.__name__
    if not hasattr(cls, "__typenames__"):
        raise ValidationError(f"{msg!r} is not an LCM message")
    for field, tname, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
        where = f"{tname_cls}.{field}"
        value = getattr(msg, field)
        limit = _LIMITS.get((tname_cls, field))
        if dims is None:
            _check_scalar(tname, value, where, limit)
            prefix = _BITSETS.get((tname_cls, field))
            if prefix is not None:
                known = 0
                for name in dir(cls):
                    if name.startswith(prefix):
                        known |= getattr(cls, name)
                if value & ~known:
                    raise ValidationError(
                        f"{where} = {value}: unknown bits {value & ~known:#x} (known {prefix}* mask {known:#x})"
                    )
            else:
                values = _enum_values(cls, field) if tname in _INT_RANGES else None
                if values is not None and value not in values:
                    listed = ", ".join(f"{v} ({n})" for v, n in sorted(values.items()))
                    raise ValidationError(f"{where} = {value}: not one of {listed}")
        else:
            _check_array(msg, tname, value, dims, where, limit)
    for field in (f for (t, f) in _QUATERNIONS if t == tname_cls):
        norm = math.sqrt(sum(x * x for x in getattr(msg, field)))
        if abs(norm - 1.0) > 1e-3:
            raise ValidationError(f"{tname_cls}.{field}: norm {norm:.6f} is not 1 (tolerance 1e-3)")


_STRUCT_CODES = {"int8_t": "b", "int16_t": "h", "int32_t": "i", "int64_t": "q", "float": "f", "double": "d"}


class _FlatDecoder:
    """Decoder of a type whose fields are all numeric scalars or 1-D numeric arrays (of fixed
    size or sized by an earlier field): the message `cls.decode` gives (arrays as tuples, as
    the generated code makes them), from one `struct.unpack_from` per run of fixed-size
    fields and one per sized array, without the generated code's BytesIO and `__init__`.

    `__call__` returns None for anything but a well-formed message of exactly its length
    (wrong fingerprint, short, trailing bytes, negative count): the generated decoder then
    decides, so what is accepted or rejected, and how, does not change."""

    def __init__(self, cls):
        self.cls = cls
        self.fingerprint = cls._get_packed_fingerprint()
        self.segments = []  # ("fixed", Struct, [(field, index, count or None)]) | ("sized", field, code, size field)
        fmt, assign, index = "", [], 0
        for field, tname, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
            code = _STRUCT_CODES[tname]
            if dims is None or isinstance(dims[0], int):
                count = None if dims is None else int(dims[0])
                fmt += code if count is None else f"{count}{code}"
                assign.append((field, index, count))
                index += 1 if count is None else count
            else:
                if assign:
                    self.segments.append(("fixed", struct.Struct(">" + fmt), assign))
                fmt, assign, index = "", [], 0
                self.segments.append(("sized", field, code, dims[0]))
        if assign:
            self.segments.append(("fixed", struct.Struct(">" + fmt), assign))
        self._sized: dict[tuple[str, int], struct.Struct] = {}

    @staticmethod
    def supports(cls) -> bool:
        return all(t in _STRUCT_CODES and (d is None or len(d) == 1)
                   for t, d in zip(cls.__typenames__, cls.__dimensions__))

    def __call__(self, data):
        if type(data) is not bytes or data[:8] != self.fingerprint:
            return None
        size = len(data)
        off = 8
        msg = object.__new__(self.cls)
        for seg in self.segments:
            if seg[0] == "fixed":
                st = seg[1]
                if off + st.size > size:
                    return None
                vals = st.unpack_from(data, off)
                off += st.size
                for field, i, count in seg[2]:
                    setattr(msg, field, vals[i] if count is None else vals[i:i + count])
            else:
                _, field, code, size_field = seg
                n = getattr(msg, size_field)
                if n < 0:
                    return None
                st = self._sized.get((code, n))
                if st is None:
                    st = self._sized[(code, n)] = struct.Struct(f">{n}{code}")
                if off + st.size > size:
                    return None
                setattr(msg, field, st.unpack_from(data, off))
                off += st.size
        return msg if off == size else None


_DECODERS: dict[type, _FlatDecoder | None] = {}


def decode(cls, data: bytes):
    """Decode `data` as `cls` and validate it; any failure is a ValidationError."""
    fast = _DECODERS.get(cls, False)
    if fast is False:
        fast = _DECODERS[cls] = _FlatDecoder(cls) if _FlatDecoder.supports(cls) else None
    msg = fast(data) if fast is not None else None
    if msg is None:
        try:
            msg = cls.decode(data)
        except Exception as exc:  # lcm's decoders raise ValueError, struct.error, UnicodeDecodeError, ...
            raise ValidationError(f"{cls.__name__}: cannot decode {len(data)} bytes: {exc}") from None
    validate(msg)
    return msg


ALL_TYPES = tuple(
    getattr(bglcm, name) for name in sorted(dir(bglcm)) if name.endswith("_t")
)
"""Every generated message type."""
