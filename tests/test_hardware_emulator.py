"""The pty emulators answer like the devices: real bytes through pyserial."""
import time

import pytest
import serial

from cpgjax.hardware import dynamixel as dxl
from cpgjax.hardware import emulator
from cpgjax.hardware import maestro as ms


def ask(port, data, n, timeout=2.0):
    port.write(data)
    end, buf = time.monotonic() + timeout, b""
    while len(buf) < n and time.monotonic() < end:
        buf += port.read(n - len(buf))
        time.sleep(0.001)
    return buf


def ask_dxl(port, data, timeout=2.0):
    port.write(data)
    r, end = dxl.PacketReader(), time.monotonic() + timeout
    while time.monotonic() < end:
        got = r.feed(port.read(256))
        if got:
            return got[0]
        time.sleep(0.001)
    return None


def read_answers(port, n, timeout=1.0):
    """Up to ``n`` packets from the port, within ``timeout``."""
    r, got, end = dxl.PacketReader(), [], time.monotonic() + timeout
    while time.monotonic() < end and len(got) < n:
        got += r.feed(port.read(256))
        time.sleep(0.001)
    return got


def positions(port, ids):
    """The present positions a Sync Read of ``ids`` answers."""
    port.write(dxl.present_positions(ids))
    return dxl.sync_read_values(read_answers(port, len(ids)), ids, 4)


def test_maestro_emulator_commands_split_bytes_and_errors():
    with emulator.MaestroEmulator(crc=True) as dev, serial.Serial(dev.port, timeout=0) as port:
        pkt = ms.with_crc(ms.set_multiple_targets(3, [6000, 7000]))
        for b in pkt:  # one byte per write: framing across reads
            port.write(bytes((b,)))
            time.sleep(0.001)
        time.sleep(0.05)
        assert dev.targets[3:5] == [6000, 7000]
        assert ms.decode_u16(ask(port, ms.with_crc(ms.get_position(4)), 2)) == 7000
        assert ms.decode_u16(ask(port, ms.with_crc(ms.get_errors()), 2)) == 0
        port.write(ms.set_target(3, 5000) + b"\x00")  # wrong CRC byte
        time.sleep(0.05)
        assert dev.targets[3] == 0  # an error sends servos home (off)
        assert ms.decode_u16(ask(port, ms.with_crc(ms.get_errors()), 2)) == ms.ERR_CRC
        assert ms.decode_u16(ask(port, ms.with_crc(ms.get_errors()), 2)) == 0  # Get Errors cleared it
        # the Pololu protocol for another device number is ignored
        port.write(ms.with_crc(ms.pololu(ms.set_target(0, 6000), 13)))
        time.sleep(0.05)
        assert dev.targets[0] == 0


def test_maestro_emulator_serial_timeout_goes_home():
    with emulator.MaestroEmulator(serial_timeout=0.1) as dev, serial.Serial(dev.port, timeout=0) as port:
        port.write(ms.set_target(1, 6000))
        time.sleep(0.03)
        assert dev.targets[1] == 6000
        time.sleep(0.25)
        assert dev.targets[1] == 0 and dev.errors & ms.ERR_TIMEOUT


def test_micro_maestro_rejects_set_multiple_targets():
    with emulator.MaestroEmulator(model="micro", channels=6) as dev, serial.Serial(dev.port, timeout=0) as port:
        port.write(ms.set_multiple_targets(0, [6000]) + ms.set_target(6, 6000))
        time.sleep(0.05)
        assert dev.error_log == [ms.ERR_PROTOCOL, ms.ERR_PROTOCOL]  # no 0x9F; no channel 6 on a Micro


def test_dynamixel_emulator_control_table_rules():
    with emulator.DynamixelEmulator(ids=(1, 2)) as dev, serial.Serial(dev.port, timeout=0) as port:
        p = ask_dxl(port, dxl.ping(1))
        assert p.id == 1 and dxl.value_of(p.params[:2]) == 1020
        assert ask_dxl(port, dxl.write(1, dxl.MODEL_NUMBER, 5)).error == dxl.ERR_ACCESS  # read-only
        assert ask_dxl(port, dxl.write(1, dxl.TORQUE_ENABLE, 1)).error == 0
        assert ask_dxl(port, dxl.write(1, dxl.OPERATING_MODE, 1)).error == dxl.ERR_ACCESS  # EEPROM locked by torque
        assert ask_dxl(port, dxl.packet(1, dxl.WRITE, bytes((116, 0, 1, 2)))).error == dxl.ERR_LENGTH  # half an item
        assert ask_dxl(port, dxl.write(1, dxl.GOAL_POSITION, 5000)).error == dxl.ERR_LIMIT  # beyond Max Position Limit
        assert ask_dxl(port, dxl.packet(1, 0x42)).error == dxl.ERR_INSTRUCTION
        bad = bytearray(dxl.write(1, dxl.GOAL_POSITION, 100))
        bad[-1] ^= 0xFF
        assert ask_dxl(port, bytes(bad)).error == dxl.ERR_CRC
        port.write(dxl.goal_positions([1, 2], [1000, 3000]))
        time.sleep(0.1)
        assert dxl.value_of(ask_dxl(port, dxl.read(1, dxl.PRESENT_POSITION)).params) == 1000
        assert dev.servos[2].get(116, 4) == 3000 and dev.sync_writes == 1


def test_dynamixel_emulator_bus_watchdog():
    with emulator.DynamixelEmulator(ids=(1,)) as dev, serial.Serial(dev.port, timeout=0) as port:
        assert ask_dxl(port, dxl.write(1, dxl.TORQUE_ENABLE, 1)).error == 0
        port.write(dxl.bus_watchdog([1], 0.06))
        time.sleep(0.2)  # silence longer than 60 ms
        assert dxl.value_of(ask_dxl(port, dxl.read(1, dxl.BUS_WATCHDOG)).params) == -1
        assert ask_dxl(port, dxl.write(1, dxl.GOAL_POSITION, 1000)).error == dxl.ERR_RANGE
        assert ask_dxl(port, dxl.write(1, dxl.BUS_WATCHDOG, 0)).error == 0  # clears the error
        assert ask_dxl(port, dxl.write(1, dxl.GOAL_POSITION, 1000)).error == 0


def test_disconnect_makes_host_io_fail():
    dev = emulator.MaestroEmulator()
    with dev:
        port = serial.Serial(dev.port, timeout=0, write_timeout=0.5)
        port.write(ms.get_errors())
        dev.disconnect()
        with pytest.raises(serial.SerialException):
            for _ in range(10):
                port.write(ms.set_target(0, 6000))
                time.sleep(0.01)
        port.close()


# ---------------------------------------------------------------- Sync Read, a hand on a servo, spoiled reads


def test_emulator_answers_a_sync_read_one_status_packet_per_id_in_the_order_asked():
    with emulator.DynamixelEmulator(ids=(1, 2, 3), max_counts_per_s=None) as dev, serial.Serial(dev.port, timeout=0) as port:
        port.write(dxl.torque([1, 2, 3], True) + dxl.goal_positions([1, 2, 3], [1000, 2000, 3000]))
        time.sleep(0.02)
        port.write(dxl.present_positions([3, 1]))
        got = read_answers(port, 2)
        assert [p.id for p in got] == [3, 1] and dxl.sync_read_values(got, [3, 1], 4) == [3000, 1000]
        # an ID that is not on the bus does not answer; the others still do
        port.write(dxl.present_positions([9, 2]))
        assert [p.id for p in read_answers(port, 2, timeout=0.2)] == [2]
        assert dev.sync_reads == 2


def test_emulator_present_position_follows_the_goal_at_its_speed():
    with emulator.DynamixelEmulator(ids=(1,), max_counts_per_s=2000.0) as dev, serial.Serial(dev.port, timeout=0) as port:
        port.write(dxl.torque([1], True) + dxl.goal_positions([1], [1000]))  # 1048 counts away: 0.52 s
        time.sleep(0.1)
        (mid,) = positions(port, [1])
        assert 1000 < mid < 2048, mid
        time.sleep(0.7)
        assert positions(port, [1]) == [1000] and dev.state()["present"] == {1: 1000}


def test_a_held_servo_ignores_its_goals_and_reports_where_it_is_held():
    with emulator.DynamixelEmulator(ids=(1, 2), max_counts_per_s=None) as dev, serial.Serial(dev.port, timeout=0) as port:
        port.write(dxl.torque((1, 2), True) + dxl.goal_positions((1, 2), [1500, 1500]))
        time.sleep(0.02)
        dev.hold(1)  # where it is
        port.write(dxl.goal_positions((1, 2), [2500, 2500]))
        time.sleep(0.02)
        assert positions(port, (1, 2)) == [1500, 2500]
        dev.hold(2, 1800)
        assert positions(port, (1, 2)) == [1500, 1800] and dev.state()["held"] == {1: 1500.0, 2: 1800.0}
        assert dev.state()["goal"] == {1: 2500, 2: 2500}  # the goals were taken; only the hand keeps the servos back
        dev.let_go(1)
        dev.let_go(2)
        assert positions(port, (1, 2)) == [2500, 2500] and dev.state()["held"] == {1: None, 2: None}


def test_spoiled_reads_are_garbled_or_lost_then_answered_again():
    with emulator.DynamixelEmulator(ids=(1, 2), max_counts_per_s=None) as dev, serial.Serial(dev.port, timeout=0) as port:
        dev.spoil_reads(1, "crc", after=1)
        assert positions(port, (1, 2)) == [2048, 2048]
        port.write(dxl.present_positions((1, 2)))
        got = read_answers(port, 2)
        assert isinstance(got[0], dxl.BadPacket) and got[0].reason == "crc" and got[1].id == 2
        assert positions(port, (1, 2)) == [2048, 2048]
        dev.spoil_reads(1, "silent")
        port.write(dxl.present_positions((1, 2)))
        assert read_answers(port, 2, timeout=0.2) == []
        assert positions(port, (1, 2)) == [2048, 2048] and dev.spoiled == 2 and dev.sync_reads == 5
        with pytest.raises(ValueError):
            dev.spoil_reads(1, "noise")
