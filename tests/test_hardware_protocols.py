"""Golden bytes and stream decoding for the Maestro and DYNAMIXEL protocols.

Golden packets marked (guide) / (e-Manual) are the worked examples of the
Pololu Maestro User's Guide (0J40, sections 5.c-5.e) and the ROBOTIS
e-Manual "Protocol 2.0" page; the others follow from the documented field
layout and are checked field by field.
"""
import random

import pytest

from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware import maestro as ms

H = bytes.fromhex


# ------------------------------------------------------------------ Maestro


def test_maestro_set_target_golden():
    assert ms.set_target(2, 6000) == H("84 02 70 2E")  # (guide 5.e) channel 2 -> 1500 µs
    assert ms.set_target(0, 6000) == H("84 00 70 2E")  # (guide 5.c)
    assert ms.set_target(5, 0) == H("84 05 00 00")  # target 0: pulses off


def test_maestro_pololu_protocol_golden():
    # (guide 5.c) channel 0 -> 1500 µs on device number 12.
    assert ms.pololu(ms.set_target(0, 6000), 12) == H("AA 0C 04 00 70 2E")
    assert ms.pololu(ms.get_errors(), 12) == H("AA 0C 21")
    assert ms.pololu(ms.get_position(1), 7) == H("AA 07 10 01")
    assert ms.pololu(ms.set_multiple_targets(3, [0, 6000]), 12) == H("AA 0C 1F 02 03 00 00 70 2E")


def test_maestro_set_multiple_targets_golden():
    # (guide 5.e) channel 3 off, channel 4 to 1500 µs.
    assert ms.set_multiple_targets(3, [0, 6000]) == H("9F 02 03 00 00 70 2E")


def test_maestro_speed_acceleration_golden():
    assert ms.set_speed(5, 140) == H("87 05 0C 01")  # (guide 5.e) speed 140 on channel 5
    # Same 7-bit split: 255 = 0b1_1111111.
    assert ms.set_acceleration(1, 255) == H("89 01 7F 01")
    assert ms.set_acceleration(5, 4) == H("89 05 04 00")
    assert ms.set_speed(0, 0) == H("87 00 00 00")


def test_maestro_queries_golden():
    assert ms.get_position(0) == H("90 00")
    assert ms.get_errors() == H("A1")
    assert ms.go_home() == H("A2")
    # Replies are two plain bytes, low first.
    assert ms.decode_u16(H("70 17")) == 0x1770 == 6000
    assert ms.decode_u16(H("18 00")) == ms.ERR_CRC | ms.ERR_PROTOCOL
    assert ms.error_names(ms.ERR_CRC | ms.ERR_TIMEOUT) == ["serial CRC error", "serial timeout"]


def test_maestro_crc7_golden():
    assert ms.crc7(H("83 01")) == 0x17  # (guide 5.d) worked example
    assert ms.with_crc(H("83 01")) == H("83 01 17")
    # The CRC byte has its MSB clear, as the Maestro requires.
    rng = random.Random(0)
    for _ in range(200):
        pkt = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
        assert 0 <= ms.crc7(pkt) < 0x80


def test_maestro_encoders_reject_out_of_range():
    with pytest.raises(ValueError):
        ms.set_target(0, 1 << 14)
    with pytest.raises(ValueError):
        ms.set_target(128, 6000)
    with pytest.raises(ValueError):
        ms.set_multiple_targets(0, [])


def test_maestro_targets_packet_batches_by_model():
    chans, vals = [0, 1, 2, 5, 6], [4000, 5000, 6000, 7000, 8000]
    mini = ms.targets_packet(chans, vals, multi=True)
    # Two runs of consecutive channels: 0-2 and 5-6.
    assert mini == ms.set_multiple_targets(0, vals[:3]) + ms.set_multiple_targets(5, vals[3:])
    micro = ms.targets_packet(chans, vals, multi=False)
    assert micro == b"".join(ms.set_target(c, v) for c, v in zip(chans, vals))
    assert ms.SET_MULTIPLE_TARGETS not in micro  # the Micro Maestro has no 0x9F
    framed = ms.targets_packet([0], [6000], multi=True, protocol="pololu", device=12, crc=True)
    body = H("AA 0C 1F 01 00 70 2E")
    assert framed == body + bytes((ms.crc7(body),))


def fed_in_pieces(decoder, data: bytes, rng, most: int) -> list:
    """What ``decoder.feed`` returns for ``data`` fed in random pieces of 1..``most`` bytes."""
    out, i = [], 0
    while i < len(data):
        n = rng.randrange(1, most + 1)
        out += decoder.feed(data[i:i + n])
        i += n
    return out


def _maestro_stream():
    return (ms.set_target(2, 6000) + ms.set_multiple_targets(3, [0, 6000]) + ms.get_errors()
            + ms.pololu(ms.set_speed(5, 140), 12) + ms.get_position(4))


def test_maestro_parser_same_result_for_any_split():
    stream = _maestro_stream()
    whole = ms.Parser().feed(stream)
    assert [c.command for c in whole] == [0x84, 0x9F, 0xA1, 0x87, 0x90]
    assert whole[0].value() == 6000 and whole[3].device == 12 and whole[3].value() == 140
    rng = random.Random(1)
    for _ in range(50):
        assert fed_in_pieces(ms.Parser(), stream, rng, 4) == whole
    one = ms.Parser()
    assert sum((one.feed(bytes((b,))) for b in stream), []) == whole


def test_maestro_parser_protocol_and_crc_errors():
    p = ms.Parser()
    # An interrupted packet, a stray data byte, an unknown command byte.
    out = p.feed(H("84 02 70") + H("A1") + H("05") + H("FF"))
    assert out == [ms.ERR_PROTOCOL, ms.Command(0xA1, (), None), ms.ERR_PROTOCOL, ms.ERR_PROTOCOL]
    c = ms.Parser(crc=True)
    good = ms.with_crc(ms.set_target(1, 6000))
    bad = good[:-1] + bytes(((good[-1] + 1) & 0x7F,))
    assert c.feed(good + bad) == [ms.Command(0x84, (1, 0x70, 0x2E), None), ms.ERR_CRC]
    micro = ms.Parser(multi=False)
    assert micro.feed(ms.set_multiple_targets(0, [6000]))[0] == ms.ERR_PROTOCOL


# ------------------------------------------------------------------ DYNAMIXEL


def test_dxl_crc16_golden():
    assert dxl.crc16(H("FF FF FD 00 01 03 00 01")) == 0x4E19  # (e-Manual) Ping ID 1


def test_dxl_ping_golden():
    assert dxl.ping(1) == H("FF FF FD 00 01 03 00 01 19 4E")  # (e-Manual)
    assert dxl.ping(dxl.BROADCAST) == H("FF FF FD 00 FE 03 00 01 31 42")  # (e-Manual)


def test_dxl_read_write_golden():
    # (e-Manual) Read Present Position (132, 4 bytes) of ID 1.
    assert dxl.read(1, dxl.PRESENT_POSITION) == H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")
    # (e-Manual) Write 512 to Goal Position (116, 4 bytes) of ID 1.
    assert dxl.write(1, dxl.GOAL_POSITION, 512) == H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")


def test_dxl_sync_write_goal_position_golden():
    # (e-Manual) ID 1 -> 150, ID 2 -> 170 at Goal Position (116, 4 bytes).
    assert dxl.goal_positions([1, 2], [150, 170]) == H(
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87")


def test_dxl_torque_and_watchdog_layout():
    pkt = dxl.torque([1, 2], False)
    # Sync Write, broadcast, address 64, 1 byte, (ID, 0) pairs; length = 4 + 2*2 params + 3.
    assert pkt[:8] == H("FF FF FD 00 FE 0B 00 83") and pkt[8:16] == H("40 00 01 00 01 00 02 00")
    assert dxl.crc16(pkt[:-2]) == int.from_bytes(pkt[-2:], "little")
    on = dxl.write(3, dxl.TORQUE_ENABLE, 1)
    assert on[4] == 3 and on[7] == dxl.WRITE and on[8:11] == H("40 00 01")
    wd = dxl.bus_watchdog([1], 0.1)  # 100 ms = 5 units of 20 ms at address 98
    assert wd[8:14] == H("62 00 01 00 01 05")
    assert dxl.bus_watchdog([1], 0.101)[13] == 6  # rounds up, never shorter than asked
    with pytest.raises(ValueError):
        dxl.bus_watchdog([1], 3.0)


def test_dxl_status_packets_golden_decode():
    r = dxl.PacketReader()
    ping_status = H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")  # (e-Manual) XM430-W210, fw 38
    read_status = H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")  # (e-Manual) position 166
    write_status = H("FF FF FD 00 01 04 00 55 00 A1 0C")  # (e-Manual)
    out = r.feed(ping_status + read_status + write_status)
    assert out[0] == dxl.Packet(1, dxl.STATUS, H("06 04 26"), 0)
    assert int.from_bytes(out[0].params[:2], "little") == 1030
    assert dxl.value_of(out[1].params) == 166
    assert out[2] == dxl.Packet(1, dxl.STATUS, b"", 0)
    assert dxl.status(1, 0, H("06 04 26")) == ping_status
    assert dxl.status(1, 0) == write_status


def test_dxl_status_error_bits():
    assert dxl.error_text(dxl.ERR_CRC) == "CRC error"
    assert dxl.error_text(dxl.ALERT | dxl.ERR_RANGE) == "data range error, hardware alert"
    assert dxl.error_text(0) == "no error"
    assert dxl.hardware_error_text(0b100100) == "overheating error, overload error"
    p = dxl.PacketReader().feed(dxl.status(7, dxl.ALERT | dxl.ERR_ACCESS))[0]
    assert p.id == 7 and p.error & 0x7F == dxl.ERR_ACCESS and p.error & dxl.ALERT


def test_dxl_byte_stuffing():
    assert dxl.stuff(H("FF FF FD")) == H("FF FF FD FD")
    assert dxl.stuff(H("FF FF FF FD 00")) == H("FF FF FF FD FD 00")
    assert dxl.stuff(H("FF FD FF FF FD FD")) == H("FF FD FF FF FD FD FD")
    rng = random.Random(2)
    for _ in range(300):
        body = bytes(rng.choice((0xFF, 0xFD, 0x00, rng.randrange(256))) for _ in range(rng.randrange(0, 16)))
        s = dxl.stuff(body)
        assert dxl.unstuff(s) == body
        # Every FF FF FD inside a stuffed body is followed by the stuffing FD.
        assert all(s[i + 3:i + 4] == b"\xfd" for i in range(len(s) - 2) if s[i:i + 3] == b"\xff\xff\xfd")
    # Goal 0x00FDFFFF puts FF FF FD in the parameters: the length counts the stuffed byte.
    pkt = dxl.write(1, dxl.GOAL_POSITION, 0x00FDFFFF)
    assert pkt[5] == 10 and pkt[7:15] == H("03 74 00 FF FF FD FD 00")
    got = dxl.PacketReader().feed(pkt)[0]
    assert got.params == H("74 00 FF FF FD 00")


def test_dxl_reader_same_result_for_any_split_and_garbage():
    stream = (dxl.ping(1) + dxl.goal_positions([1, 2], [150, 170]) + dxl.write(1, dxl.GOAL_POSITION, 0x00FDFFFF)
              + dxl.status(2, 0, H("A6 00 00 00")))
    whole = dxl.PacketReader().feed(stream)
    assert [p.instruction for p in whole] == [dxl.PING, dxl.SYNC_WRITE, dxl.WRITE, dxl.STATUS]
    rng = random.Random(3)
    for _ in range(50):
        noisy = bytes(rng.randrange(256) for _ in range(5)).replace(b"\xff", b"\x00") + stream
        assert fed_in_pieces(dxl.PacketReader(), noisy, rng, 8) == whole


def test_dxl_reader_reports_crc_error_and_resyncs():
    good = dxl.ping(1)
    bad = bytearray(dxl.write(1, dxl.GOAL_POSITION, 512))
    bad[9] ^= 0x01
    out = dxl.PacketReader().feed(bytes(bad) + good)
    assert isinstance(out[0], dxl.BadPacket) and out[0].reason == "crc"
    assert out[1] == dxl.Packet(1, dxl.PING, b"", 0)


# (e-Manual) Sync Read of Present Position (132, 4 bytes) from IDs 1 and 2, and their answers: 166 and 2079.
SYNC_READ_1_2 = H("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")
ANSWER_1 = H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")
ANSWER_2 = H("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE")


def test_dxl_sync_read_golden():
    assert dxl.present_positions([1, 2]) == SYNC_READ_1_2
    assert dxl.sync_read(dxl.PRESENT_POSITION, [1, 2]) == SYNC_READ_1_2
    assert dxl.status(1, 0, (166).to_bytes(4, "little")) == ANSWER_1
    assert dxl.status(2, 0, (2079).to_bytes(4, "little")) == ANSWER_2
    # Layout for any IDs: broadcast, instruction 0x82, address and length low byte first, then the IDs.
    pkt = dxl.sync_read(dxl.HARDWARE_ERROR_STATUS, [7, 3, 9])
    assert pkt[4] == dxl.BROADCAST and pkt[5:7] == H("0A 00") and pkt[7:15] == H("82 46 00 01 00 07 03 09")
    assert dxl.crc16(pkt[:-2]) == int.from_bytes(pkt[-2:], "little")
    with pytest.raises(ValueError):
        dxl.sync_read(dxl.PRESENT_POSITION, [])
    with pytest.raises(ValueError):
        dxl.sync_read(dxl.PRESENT_POSITION, [1, dxl.BROADCAST])


def test_dxl_sync_read_answers_decode_in_any_pieces():
    assert dxl.decode_present_positions(ANSWER_1 + ANSWER_2, [1, 2]) == [166, 2079]
    negative = dxl.status(3, 0, (-5).to_bytes(4, "little", signed=True))  # extended position mode
    assert dxl.decode_present_positions(negative, [3]) == [-5]
    rng = random.Random(4)
    for _ in range(30):
        got = fed_in_pieces(dxl.PacketReader(), ANSWER_1 + ANSWER_2, rng, 5)
        assert dxl.sync_read_values(got, [1, 2], 4) == [166, 2079]


@pytest.mark.parametrize("answers, problem", [
    (ANSWER_1, "no answer from DYNAMIXEL ID 2"),
    (b"", "no answer from DYNAMIXEL ID 1"),
    (ANSWER_2 + ANSWER_1, "ID 2 answered where ID 1 answers"),
    (ANSWER_1[:-1] + b"\x00" + ANSWER_2, "bad status packet (crc) where ID 1 answers"),
    (ANSWER_1 + dxl.status(2, dxl.ERR_ACCESS), "DYNAMIXEL ID 2 reports access error"),
    (ANSWER_1 + dxl.status(2, 0, H("1F 08")), "DYNAMIXEL ID 2 answered 2 bytes, expected 4"),
    (ANSWER_1 + ANSWER_2 + ANSWER_2, "1 status packet(s) more than the 2 IDs asked"),
    (ANSWER_1 + ANSWER_2[:-3], "12 byte(s) outside any whole status packet"),
    (b"\x00" + ANSWER_1 + ANSWER_2, "1 byte(s) outside any whole status packet"),
    (ANSWER_1 + SYNC_READ_1_2, "instruction 0x82 where ID 2 answers"),
])
def test_dxl_sync_read_bad_answers_say_what(answers, problem):
    with pytest.raises(dxl.BadReply) as e:
        dxl.decode_present_positions(answers, [1, 2])
    assert str(e.value) == problem
