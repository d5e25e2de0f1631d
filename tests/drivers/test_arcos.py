"""The ARCOS codec against packets worked out by hand from the protocol's definition, and fuzzed."""

import math
import struct

import numpy as np
import pytest

from roverbed.drivers.arcos import (ENABLE, RVEL, SAY, SYNC0, SYNC1, VEL, VEL2, SIP, Config, PacketStream, SyncReply,
                                    checksum, decode_command, packet, parse_packets, robot_params, vel2_arg,
                                    vel2_split)
from roverbed.vehicles import P3AT


def test_packets_by_hand():
    # SYNC0: no argument; count 3 (command + 2 checksum bytes); checksum of the single byte 0x00 is 0x0000
    assert packet(SYNC0) == bytes.fromhex("FAFB03000000")
    assert packet(SYNC1) == bytes.fromhex("FAFB03010001")  # odd single byte XOR-ed into the low byte
    # ENABLE 1: data 04 3B 01 00 -> 0x043B + 0x0100 = 0x053B
    assert packet(ENABLE, 1) == bytes.fromhex("FAFB06043B0100053B")
    # VEL -100: negative type 0x1B, |arg| = 0x0064 low byte first; 0x0B1B + 0x6400 = 0x6F1B
    assert packet(VEL, -100) == bytes.fromhex("FAFB060B1B64006F1B")
    # VEL 1000 = 0x03E8: data 0B 3B E8 03 -> 0x0B3B + 0xE803 = 0xF33E
    assert packet(VEL, 1000) == bytes.fromhex("FAFB060B3BE803F33E")
    assert checksum(bytes([1, 2, 3])) == (0x0102 ^ 0x03)
    assert checksum(bytes([0xFF, 0xFF, 0x00, 0x02])) == 0x0001  # 16-bit wrap-around


def test_string_and_vel2_arguments_by_hand():
    # SAY "hi": 0F 2B 02 'h' 'i' 00 -> 0x0F2B + 0x0268 + 0x6900 = 0x7A93
    assert packet(SAY, "hi") == bytes.fromhex("FAFB080F2B026869007A93")
    assert decode_command(packet(SAY, "hi")[3:-2]).arg == b"hi"
    # VEL2 left -300 mm/s (-15 steps of 20: 0xF1), right 260 (13: 0x0D): 0xF10D = -3827 as 16 bits signed,
    # sent as NINTARG 3827 = 0x0EF3: data 20 1B F3 0E -> 0x201B + 0xF30E = 0x1329 (16 bits)
    assert vel2_arg(-300, 260, 20.0) == 0xF10D - 0x10000
    assert packet(VEL2, vel2_arg(-300, 260, 20.0)) == bytes.fromhex("FAFB06201BF30E1329")
    assert vel2_split(0xF10D - 0x10000, 20.0) == (-300.0, 260.0)
    assert vel2_arg(5000, -5000, 20.0) == (127 << 8 | 0x81)  # bounded to ±127 steps


def test_packet_validation():
    with pytest.raises(ValueError, match="`command`"):
        packet(256)
    with pytest.raises(ValueError, match="`arg`"):
        packet(VEL, 40000)
    with pytest.raises(ValueError, match="`arg`"):
        packet(SAY, "x" * 200)


def _frame(body):
    s = sum(int.from_bytes(body[i:i + 2], "big") for i in range(0, len(body) - 1, 2)) & 0xFFFF
    s = s ^ body[-1] if len(body) % 2 else s
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + s.to_bytes(2, "big")


def test_sip_decoded_from_hand_built_bytes():
    # x sent as 0x8005: the top bit is not part of the 15-bit counter -> 5; y 0x7FFF; th -1024 units (-90 deg)
    body = struct.pack("<BHHhhhBHhHBB", 0x33, 0x8005, 0x7FFF, -1024, -250, 300, 128, 0x0201, 12, 0x21, 45, 1) \
        + struct.pack("<BH", 3, 700)
    sip = SIP.decode(_frame(body)[3:-2])
    assert (sip.x, sip.y, sip.th, sip.left_vel, sip.right_vel, sip.battery) == (5, 0x7FFF, -1024, -250, 300, 128)
    assert sip.moving and sip.motors_enabled and sip.estop_pressed and sip.left_stalled and not sip.right_stalled
    assert sip.front_bumped and not sip.rear_bumped and sip.sonars == ((3, 700),) and sip.compass == 45
    assert SIP.decode(body[:-3] + bytes([2])) is None  # two sonar readings announced, none there
    p = robot_params("P3AT")
    assert p.heading_rad(-1024) == pytest.approx(-math.pi / 2, abs=1e-12)
    assert p.position_m(-2039) == pytest.approx(-0.948135)  # 0.465 mm per unit on a p3at


def test_encode_then_decode_keeps_every_field():
    s = SIP(x=123, y=32000, th=2047, left_vel=-7, right_vel=9, battery=121, stall=0x0100, control=-3, flags=1,
            compass=90, sonars=((0, 1), (7, 5000)), moving=True, analog_select=1, analog=2, digin=3, digout=4,
            battery_x10=125, charge_state=1, rot_vel=-45, fault_flags=0x10)
    assert SIP.decode(PacketStream().feed(s.encode())[0]) == s
    r = SyncReply("Rover 1", "Pioneer", "p3at")
    assert SyncReply.decode(PacketStream().feed(r.encode())[0]) == r
    c = Config(robot_name="rv", trans_accel=250, rot_accel=90, reset_baud=2)
    assert Config.decode(PacketStream().feed(c.encode())[0]) == c


def test_robot_types_from_the_parameter_files():
    assert robot_params("p3at").dist_conv == 0.465 and robot_params("p3at-sh").dist_conv == 1.0
    assert robot_params("p3dx").dist_conv == 0.485
    # the firmware's DiffConvFactor of the P3-AT is the thesis's identified width within 1 %: 2 / 0.0034 mm
    assert 2.0 / robot_params("p3at").diff_conv / 1000.0 == pytest.approx(P3AT.effective_width_m, rel=0.01)
    with pytest.raises(ValueError, match="unknown"):
        robot_params("hovercraft")


def test_parse_skips_garbage_and_bad_checksums():
    good = packet(VEL, 250)
    bad = bytearray(packet(RVEL, 5))
    bad[-1] ^= 0xFF
    buf = bytearray(b"\x00\x13junk" + bytes(bad) + good + good[:4])
    got = parse_packets(buf)
    assert got == [good[3:-2]]
    assert bytes(buf) == good[:4]  # the partial packet waits for its rest
    buf += good[4:]
    assert parse_packets(buf) == [good[3:-2]] and not buf


def test_fuzzed_stream_resynchronises_and_counts_every_refusal():
    rng = np.random.default_rng(7)
    stream, want, data = PacketStream(), [], b""
    n_bad_sum = n_bad_len = 0
    for _ in range(3000):
        kind = rng.integers(6)
        body = bytes(rng.integers(0, 256, rng.integers(1, 60)).astype(np.uint8))
        p = _frame(body)
        if kind <= 1:
            want.append(body)
            data += p
        elif kind == 2:  # bad checksum
            data += p[:-1] + bytes([p[-1] ^ 0x5A])
            n_bad_sum += 1
        elif kind == 3:  # wrong length: count below 3 or above 200
            data += b"\xfa\xfb" + bytes([int(rng.choice([0, 1, 2, 201, 255]))])
            n_bad_len += 1
        elif kind == 4:  # truncated, then the next packet
            data += p[:int(rng.integers(3, len(p)))]
        else:  # garbage without a header byte
            data += bytes(rng.integers(0, 0xFA, rng.integers(1, 30)).astype(np.uint8))
    data += bytes(256)  # enough to complete any false packet left open
    got, i = [], 0
    while i < len(data):  # random chunk sizes, as a serial line delivers
        k = int(rng.integers(1, 64))
        got += stream.feed(data[i:i + k])
        i += k
    assert got == want
    assert stream.packets == len(want)
    assert stream.bad_checksum >= n_bad_sum and stream.bad_length >= n_bad_len
    assert stream.garbage_bytes > 0 and stream.pending < 3


def test_random_bytes_never_raise_and_stay_bounded():
    rng = np.random.default_rng(11)
    stream = PacketStream(max_buffer=512)
    for _ in range(2000):
        raw = bytes(rng.integers(0, 256, int(rng.integers(1, 300))).astype(np.uint8))
        if rng.random() < 0.2:
            raw = b"\xfa\xfb" + raw
        for body in stream.feed(raw):
            decode_command(body), SIP.decode(body), Config.decode(body), SyncReply.decode(body)
        assert stream.pending <= 512
    assert stream.refused > 0 and stream.garbage_bytes > 0
