"""MIT-mode codec: golden bytes from the documented bit layout, round trips, clamps, fuzz."""

from __future__ import annotations

import random
from fractions import Fraction

import numpy as np
import pytest

from bgloco.tools.can_bridge import codec
from bgloco.tools.can_bridge.codec import (
    PRESETS,
    Clamped,
    FrameError,
    MotorCommand,
    MotorModelRanges,
    MotorReply,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
    encode_reply,
    special_frame,
)

OPEN = PRESETS["open_firmware_default"]
AK = PRESETS["AK80-9"]


# --- independent reference packing (exact rationals, one 64-bit word) ---------


def ref_uint(x: str | float, lo: float, hi: float, bits: int) -> int:
    """u = floor((x − min)·(2^n − 1)/(max − min)) in exact arithmetic, after clamping."""
    x, lo, hi = Fraction(x), Fraction(lo), Fraction(hi)
    x = min(max(x, lo), hi)
    return int((x - lo) * ((1 << bits) - 1) // (hi - lo))


def ref_command(r: MotorModelRanges, p, v, kp, kd, t) -> bytes:
    word = (
        ref_uint(p, r.p_min, r.p_max, 16) << 48
        | ref_uint(v, r.v_min, r.v_max, 12) << 36
        | ref_uint(kp, r.kp_min, r.kp_max, 12) << 24
        | ref_uint(kd, r.kd_min, r.kd_max, 12) << 12
        | ref_uint(t, r.t_min, r.t_max, 12)
    )
    return word.to_bytes(8, "big")


def ref_reply(r: MotorModelRanges, motor_id: int, p, v, t, tail: bytes = b"") -> bytes:
    word = (
        ref_uint(p, r.p_min, r.p_max, 16) << 24
        | ref_uint(v, r.v_min, r.v_max, 12) << 12
        | ref_uint(t, r.t_min, r.t_max, 12)
    )
    return bytes([motor_id]) + word.to_bytes(5, "big") + tail


COMMAND_CASES = [
    # (ranges, p, v, kp, kd, t) as decimal strings so the reference is exact
    (OPEN, "0", "0", "0", "0", "0"),
    (OPEN, "1.2345", "-3.21", "37.5", "0.82", "-4.4"),
    (OPEN, "-12.5", "65", "500", "5", "18"),
    (OPEN, "12.5", "-65", "0", "0", "-18"),
    (AK, "-0.7", "12.25", "250.1", "2.5", "17.99"),
    (PRESETS["AK80-64"], "3.14159", "-7.9", "123.456", "4.999", "-100.5"),
    (PRESETS["AK80-6"], "-9.87", "70.2", "1.0", "0.01", "11.5"),
]


@pytest.mark.parametrize("case", COMMAND_CASES, ids=lambda c: f"{c[0].name}:{c[1]}")
def test_command_golden_bytes(case):
    r, p, v, kp, kd, t = case
    data, clamped = encode_command(MotorCommand(float(p), float(v), float(kp), float(kd), float(t)), r)
    assert data == ref_command(r, p, v, kp, kd, t)
    assert clamped == Clamped.NONE


def test_command_golden_literals():
    # Hand-computed from the table: p=0 → 32767 (7FFF), v=0 → 2047 (7FF), t=0 → 2047.
    assert encode_command(MotorCommand(0, 0, 0, 0, 0), OPEN).data.hex() == "7fff7ff0000007ff"
    # All fields at their maxima: every bit set.
    assert encode_command(MotorCommand(12.5, 65, 500, 5, 18), OPEN).data.hex() == "ff" * 8
    # All at their minima: every bit clear.
    assert encode_command(MotorCommand(-12.5, -65, 0, 0, -18), OPEN).data.hex() == "00" * 8


def test_command_field_positions():
    """Each field alone moves exactly its documented bits."""
    base = int.from_bytes(encode_command(MotorCommand(-12.5, -65, 0, 0, -18), OPEN).data, "big")
    assert base == 0
    masks = {
        "p": (MotorCommand(12.5, -65, 0, 0, -18), 0xFFFF << 48),
        "v": (MotorCommand(-12.5, 65, 0, 0, -18), 0xFFF << 36),
        "kp": (MotorCommand(-12.5, -65, 500, 0, -18), 0xFFF << 24),
        "kd": (MotorCommand(-12.5, -65, 0, 5, -18), 0xFFF << 12),
        "t": (MotorCommand(-12.5, -65, 0, 0, 18), 0xFFF),
    }
    for name, (cmd, mask) in masks.items():
        assert int.from_bytes(encode_command(cmd, OPEN).data, "big") == mask, name


def test_command_round_trip_within_one_lsb():
    rng = np.random.default_rng(1)
    for r in PRESETS.values():
        for _ in range(300):
            x = [rng.uniform(lo, hi) for lo, hi in ((r.p_min, r.p_max), (r.v_min, r.v_max),
                                                    (r.kp_min, r.kp_max), (r.kd_min, r.kd_max),
                                                    (r.t_min, r.t_max))]
            back = decode_command(encode_command(MotorCommand(*x), r).data, r)
            for val, got, f in zip(x, (back.p_des, back.v_des, back.kp, back.kd, back.t_ff),
                                   ("p", "v", "kp", "kd", "t")):
                assert abs(got - val) <= r.lsb(f) * (1 + 1e-9), (r.name, f, val, got)


def test_command_clamps_and_reports():
    data, clamped = encode_command(MotorCommand(100.0, -1e3, 900.0, -1.0, 40.0), OPEN)
    assert clamped == Clamped.P | Clamped.V | Clamped.KP | Clamped.KD | Clamped.T
    assert data == ref_command(OPEN, "12.5", "-65", "500", "0", "18")
    back = decode_command(data, OPEN)
    assert (back.p_des, back.v_des, back.kp, back.kd, back.t_ff) == (12.5, -65.0, 500.0, 0.0, 18.0)
    _, clamped = encode_command(MotorCommand(0.0, 0.0, 10.0, 1.0, -30.0), AK)
    assert clamped == Clamped.T


def test_command_refuses_nan():
    with pytest.raises(ValueError, match="not finite"):
        encode_command(MotorCommand(float("nan"), 0, 0, 0, 0), OPEN)


@pytest.mark.parametrize("r", [OPEN, AK, PRESETS["AK10-9"]], ids=lambda r: r.name)
def test_reply_golden_bytes(r):
    for dlc in (6, 7, 8):
        reply = MotorReply(motor_id=7, p=-2.25, v=10.5, t=-3.3, temperature_c=47.0, bus_voltage_v=24.0, error_code=2)
        data, clamped = encode_reply(reply, r, dlc=dlc)
        if r.family == "ak":
            tail = bytes([47, 2])[: dlc - 6]
        else:
            tail = bytes([ref_uint("24", 0, 40, 8), 0])[: dlc - 6]
        assert data == ref_reply(r, 7, "-2.25", "10.5", "-3.3", tail)
        assert clamped == Clamped.NONE
        back = decode_reply(data, r, expected_motor_id=7)
        assert back.dlc == dlc and back.motor_id == 7
        assert abs(back.p + 2.25) <= r.lsb("p") and abs(back.v - 10.5) <= r.lsb("v")
        assert abs(back.t + 3.3) <= r.lsb("t")
        if r.family == "ak":
            assert back.temperature_c == (47.0 if dlc >= 7 else None)
            assert back.error_code == (2 if dlc == 8 else None)
            assert back.bus_voltage_v is None
        else:
            assert back.temperature_c is None and back.error_code is None
            if dlc >= 7:
                assert abs(back.bus_voltage_v - 24.0) <= 40 / 255


def test_reply_decode_hand_vector():
    # id 3, p = 0xFFFF (max), v = 0x000 (min), t = 0x7FF (just below 0): layout of bytes 1-5.
    data = bytes([3, 0xFF, 0xFF, 0x00, 0x07, 0xFF, 40, 5])
    rep = decode_reply(data, AK)
    assert rep.motor_id == 3 and rep.p == 12.5 and rep.v == -50.0
    assert rep.t == pytest.approx(2047 * 36 / 4095 - 18)
    assert rep.temperature_c == 40.0 and rep.error_code == 5 and rep.error_name == "encoder"


def test_reply_clamped_on_encode():
    data, clamped = encode_reply(MotorReply(1, p=20.0, v=0.0, t=-99.0), OPEN)
    assert clamped == Clamped.P | Clamped.T
    back = decode_reply(data, OPEN)
    assert back.p == 12.5 and back.t == -18.0


def test_special_frames_golden():
    assert special_frame(SpecialFrame.ENTER_MOTOR_MODE).hex() == "fffffffffffffffc"
    assert special_frame(SpecialFrame.EXIT_MOTOR_MODE).hex() == "fffffffffffffffd"
    assert special_frame(SpecialFrame.SET_ZERO).hex() == "fffffffffffffffe"
    for kind in SpecialFrame:
        assert codec.special_kind(special_frame(kind)) is kind
    assert codec.special_kind(bytes.fromhex("fffffffffffffffb")) is None
    assert codec.special_kind(bytes.fromhex("fffffffffffffc")) is None


@pytest.mark.parametrize(
    "data, match",
    [
        (b"", "0 bytes"),
        (bytes(5), "5 bytes"),
        (bytes(9), "9 bytes"),
        (special_frame(SpecialFrame.ENTER_MOTOR_MODE), "special frame"),
        (special_frame(SpecialFrame.SET_ZERO), "special frame"),
        ([1, 2, 3, 4, 5, 6], "must be bytes"),
    ],
)
def test_reply_malformed_raises_frame_error(data, match):
    with pytest.raises(FrameError, match=match):
        decode_reply(data, OPEN)


def test_reply_wrong_motor_id():
    data, _ = encode_reply(MotorReply(4, 0.0, 0.0, 0.0), OPEN)
    with pytest.raises(FrameError, match="motor id 4; expected motor id 5"):
        decode_reply(data, OPEN, expected_motor_id=5)


def test_command_decode_malformed():
    with pytest.raises(FrameError, match="7 bytes"):
        decode_command(bytes(7), OPEN)
    with pytest.raises(FrameError, match="special frame"):
        decode_command(special_frame(SpecialFrame.EXIT_MOTOR_MODE), OPEN)


def test_frame_error_is_value_error():
    assert issubclass(FrameError, ValueError)


def test_presets_match_protocol_table():
    table = {  # name: (V, T) from the protocol document
        "AK80-9": (50, 18), "AK10-9": (50, 65), "AK60-6": (50, 15), "AK70-10": (50, 25),
        "AK80-6": (76, 12), "AK80-64": (8, 144),
    }
    for name, (v, t) in table.items():
        r = PRESETS[name]
        assert (r.p_min, r.p_max, r.v_min, r.v_max) == (-12.5, 12.5, -v, v)
        assert (r.kp_min, r.kp_max, r.kd_min, r.kd_max, r.t_min, r.t_max) == (0, 500, 0, 5, -t, t)
        assert r.family == "ak"
    o = PRESETS["open_firmware_default"]
    assert (o.v_min, o.v_max, o.family) == (-65, 65, "open")
    assert codec.open_firmware_ranges(20.0, 0.1, 9.0).t_max == pytest.approx(18.0)
    with pytest.raises(ValueError, match="min < max"):
        MotorModelRanges("bad", t_min=1.0, t_max=-1.0)


def test_fuzz_reply_decoder_only_frame_error():
    """100 000 random frames (lengths 0-8, random bytes and expected ids): FrameError or a sane reply."""
    rnd = random.Random(1234)
    models = list(PRESETS.values())
    specials = [special_frame(k) for k in SpecialFrame]
    blob = rnd.randbytes(100_000 * 8)
    n_ok = n_err = 0
    for k in range(100_000):
        length = rnd.randrange(9)
        data = blob[8 * k: 8 * k + length]
        if k % 97 == 0:
            data = specials[k % 3]
        r = models[k % len(models)]
        expected = rnd.randrange(256) if k % 2 else None
        if k % 5 == 0 and length >= 1:
            expected = data[0]  # exercise the matching-id path often
        try:
            rep = decode_reply(data, r, expected_motor_id=expected)
        except FrameError as exc:
            assert str(exc)
            n_err += 1
            continue
        n_ok += 1
        assert len(data) in (6, 7, 8) and codec.special_kind(data) is None
        assert r.p_min <= rep.p <= r.p_max and r.v_min <= rep.v <= r.v_max and r.t_min <= rep.t <= r.t_max
        assert expected is None or rep.motor_id == expected
    assert n_ok > 10_000 and n_err > 10_000


def test_fuzz_command_decoder_only_frame_error():
    rnd = random.Random(99)
    for _ in range(20_000):
        data = rnd.randbytes(rnd.randrange(10))
        try:
            cmd = decode_command(data, OPEN)
        except FrameError:
            continue
        assert len(data) == 8 and 0 <= cmd.kp <= 500


def test_batch_encoder_matches_scalar_encoder():
    rng = np.random.default_rng(11)
    models = list(PRESETS.values())
    ranges = [models[i % len(models)] for i in range(40)]
    table = codec.RangeTable(ranges)
    for _ in range(50):
        x = rng.uniform(-1.3, 1.3, (5, 40)) * np.array([[12.5], [70], [500], [5], [150]])
        x[2:4] = np.abs(x[2:4]) * rng.choice([1, -1, 1.2], size=(2, 40))
        x[:, 0] = [0, 0, 0, 0, 0]  # exact mid-range values too
        data, flags = codec.encode_commands(x, table)
        for i, r in enumerate(ranges):
            ref, clamped = encode_command(MotorCommand(*x[:, i]), r)
            assert data[i].tobytes() == ref and flags[i] == int(clamped)
    with pytest.raises(ValueError, match="non-finite"):
        codec.encode_commands(np.full((5, 40), np.inf), table)
