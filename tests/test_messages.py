"""LCM messages: every type round-trips; validate() rejects what it must."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from bgloco import messages
from bgloco.messages import ValidationError, validate
from bgloco.messages.validate import ALL_TYPES, _INT_RANGES, _BITSETS, enum_fields

REPO = Path(__file__).resolve().parents[1]


def _random_scalar(rng, tname):
    if tname in ("double", "float"):
        return float(np.float32(rng.normal() * 10)) if tname == "float" else float(rng.normal() * 10)
    if tname == "boolean":
        return bool(rng.integers(0, 2))
    if tname == "string":
        return "".join(rng.choice(list("abcXYZ_019 "), size=int(rng.integers(0, 12))))
    if tname == "byte":
        return int(rng.integers(0, 256))
    lo, hi = _INT_RANGES[tname]
    return int(rng.integers(max(lo, -(2**62)), min(hi, 2**62)))


def random_message(cls, rng):
    """A message of `cls` with random contents that passes validate()."""
    msg = cls()
    enums = enum_fields(cls)
    counts = {}
    fields = list(zip(cls.__slots__, cls.__typenames__, cls.__dimensions__))
    # count fields first (they size the arrays)
    dim_names = {d for _, _, dims in fields if dims for d in dims if isinstance(d, str)}
    for name in dim_names:
        counts[name] = int(rng.integers(1, 5))
        setattr(msg, name, counts[name])

    def make(tname, dims):
        if not dims:
            return _random_scalar(rng, tname)
        n = counts[dims[0]] if isinstance(dims[0], str) else int(dims[0])
        return [make(tname, dims[1:]) for _ in range(n)]

    for name, tname, dims in fields:
        if name in counts:
            continue
        if name in enums:
            value = int(rng.choice(sorted(enums[name])))
        elif (cls.__name__, name) in _BITSETS:
            prefix = _BITSETS[(cls.__name__, name)]
            bits = [getattr(cls, c) for c in dir(cls) if c.startswith(prefix)]
            value = int(sum(b for b in bits if rng.random() < 0.5))
        else:
            value = make(tname, dims)
        setattr(msg, name, value)
    for field in ("quat", "quat_WB"):
        if hasattr(msg, field):
            q = rng.normal(size=4)
            setattr(msg, field, list(q / np.linalg.norm(q)))
    if hasattr(msg, "resolution"):
        msg.resolution = 0.05
    for field in ("kp", "kd"):
        if cls.__name__ == "joint_command_t":
            setattr(msg, field, [abs(x) for x in getattr(msg, field)])
    from bgloco.messages.validate import _LIMITS
    for (tname, field), (lo, hi) in _LIMITS.items():       # scalar fields with a physical range
        if tname == cls.__name__ and isinstance(getattr(msg, field), float):
            setattr(msg, field, float(rng.uniform(lo, hi if math.isfinite(hi) else lo + 1.0)))
    return msg


def _float_paths(cls):
    return [n for n, t, _ in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__) if t in ("double", "float")]


def _array_fields(cls):
    return [(n, d) for n, d in zip(cls.__slots__, cls.__dimensions__) if d]


def _first_leaf(value):
    while isinstance(value, list):
        value = value[0]
    return value


def _set_first_leaf(msg, field, new):
    value = getattr(msg, field)
    if not isinstance(value, list):
        setattr(msg, field, new)
        return
    container = value
    while isinstance(container[0], list):
        container = container[0]
    container[0] = new


TYPE_IDS = [t.__name__ for t in ALL_TYPES]


def test_every_channel_has_a_type_and_every_type_a_channel():
    assert {c.type for c in messages.CHANNELS.values()} == set(ALL_TYPES)
    assert len(ALL_TYPES) == len(list((REPO / "lcm_types").glob("*.lcm")))


@pytest.mark.parametrize("cls", ALL_TYPES, ids=TYPE_IDS)
def test_round_trip_random_contents(cls):
    rng = np.random.default_rng(abs(hash(cls.__name__)) % 2**32)
    for _ in range(20):
        msg = random_message(cls, rng)
        validate(msg)
        back = messages.decode(cls, msg.encode())
        for field in cls.__slots__:
            a, b = getattr(msg, field), getattr(back, field)
            if isinstance(a, tuple):
                a = list(a)
            assert _normalise(a) == _normalise(b), field


def _normalise(v):
    if isinstance(v, (list, tuple)):
        return [_normalise(x) for x in v]
    if isinstance(v, bool):
        return int(v)
    return v


@pytest.mark.parametrize("cls", ALL_TYPES, ids=TYPE_IDS)
def test_every_type_starts_with_utime_and_seq(cls):
    assert cls.__slots__[:2] == ["utime", "seq"]
    assert cls.__typenames__[:2] == ["int64_t", "int64_t"]


@pytest.mark.parametrize("cls", ALL_TYPES, ids=TYPE_IDS)
def test_validate_rejects_nan_and_inf(cls):
    rng = np.random.default_rng(1)
    floats = _float_paths(cls)
    if not floats:
        pytest.skip(f"{cls.__name__} has no float field")
    for field in floats:
        for bad in (math.nan, math.inf, -math.inf):
            msg = random_message(cls, rng)
            _set_first_leaf(msg, field, bad)
            with pytest.raises(ValidationError, match=re.escape(f"{cls.__name__}.{field}")) as err:
                validate(msg)
            assert "finite" in str(err.value) or "norm" in str(err.value)


@pytest.mark.parametrize("cls", ALL_TYPES, ids=TYPE_IDS)
def test_validate_rejects_wrong_count(cls):
    rng = np.random.default_rng(2)
    arrays = _array_fields(cls)
    if not arrays:
        pytest.skip(f"{cls.__name__} has no array field")
    for field, dims in arrays:
        msg = random_message(cls, rng)
        value = getattr(msg, field)
        setattr(msg, field, list(value) + [value[0]])
        with pytest.raises(ValidationError, match=re.escape(f"{cls.__name__}.{field}")) as err:
            validate(msg)
        assert "elements" in str(err.value)
        # and the count field itself disagreeing with the array
        if isinstance(dims[0], str):
            msg = random_message(cls, rng)
            setattr(msg, dims[0], getattr(msg, dims[0]) + 1)
            with pytest.raises(ValidationError, match=str(getattr(msg, dims[0]))):
                validate(msg)


ENUM_CASES = [(t, f) for t in ALL_TYPES for f in enum_fields(t)]


@pytest.mark.parametrize("cls,field", ENUM_CASES, ids=[f"{t.__name__}.{f}" for t, f in ENUM_CASES])
def test_validate_rejects_bad_enum(cls, field):
    rng = np.random.default_rng(3)
    values = enum_fields(cls)[field]
    bad = max(values) + 1
    msg = random_message(cls, rng)
    setattr(msg, field, bad)
    with pytest.raises(ValidationError) as err:
        validate(msg)
    text = str(err.value)
    assert f"{cls.__name__}.{field} = {bad}" in text
    for name in values.values():
        assert name in text  # the limit: the allowed values are named


def test_enum_fields_are_documented_in_the_lcm_files():
    """Every enum field lists its values as constants next to it."""
    for cls in ALL_TYPES:
        text = (REPO / "lcm_types" / f"{cls.__name__}.lcm").read_text()
        for field, values in enum_fields(cls).items():
            for name in values.values():
                assert name in text


def test_every_field_has_a_unit_or_meaning_comment():
    for path in (REPO / "lcm_types").glob("*.lcm"):
        for line in path.read_text().splitlines():
            stripped = line.strip()
            if re.match(r"^(int8_t|int16_t|int32_t|int64_t|double|float|boolean|string|byte)\s", stripped):
                assert "//" in stripped, f"{path.name}: field without a comment: {stripped}"


def test_bitset_rejects_unknown_bits():
    msg = random_message(messages.bglcm.status_t, np.random.default_rng(4))
    msg.faults = 1 << 40
    with pytest.raises(ValidationError, match="unknown bits"):
        validate(msg)


def test_decode_turns_garbage_into_validation_error():
    rng = np.random.default_rng(5)
    for cls in ALL_TYPES:
        good = random_message(cls, rng).encode()
        for _ in range(200):
            n = int(rng.integers(0, len(good) + 8))
            data = bytes(rng.integers(0, 256, size=n, dtype=np.uint8))
            if rng.random() < 0.5:
                data = good[:8] + data  # right fingerprint, random body
            try:
                messages.decode(cls, data)
            except ValidationError:
                pass


def test_physical_limits_named():
    cmd = random_message(messages.bglcm.joint_command_t, np.random.default_rng(6))
    cmd.kp = [-1.0] * cmd.num_joints
    with pytest.raises(ValidationError, match=r"joint_command_t\.kp\[0\] = -1.0: outside the limit"):
        validate(cmd)


def test_joint_order_hash_is_stable_and_order_sensitive():
    a = messages.joint_order_hash(["a", "b", "c"])
    assert a == messages.joint_order_hash(["a", "b", "c"])
    assert a != messages.joint_order_hash(["b", "a", "c"])
    assert 0 <= a < 2**62
