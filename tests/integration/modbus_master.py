#!/usr/bin/python3
"""modbus_master.py HOST PORT - a pymodbus (Debian python3-pymodbus, 3.0) master
against btserver's Modbus door (proto/MODBUS.md).

Run by tests/integration/test_modbus.c with /usr/bin/python3.  It writes and
reads floats and integers, starts a render with the coil and waits for it,
reads the status block, and checks that exception codes 01, 02 and 03 come
back for an unsupported function, an address outside the map or half a
float, and a value the scene refuses -- and that a refused write changes
nothing.  Prints one "ok ..." line per check and "PASS" at the end; on the
first failure prints "FAIL: why" and exits 1.
"""
import logging
import math
import struct
import sys
import time

from pymodbus.client import ModbusTcpClient
from pymodbus.pdu import ExceptionResponse

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)

UNIT = 1


def fail(msg):
    print("FAIL: " + msg, flush=True)
    sys.exit(1)


def ok(msg):
    print("ok " + msg, flush=True)


def f2w(v):
    """float32, high word first (ABCD)."""
    hi, lo = struct.unpack(">HH", struct.pack(">f", v))
    return [hi, lo]


def w2f(words):
    return struct.unpack(">f", struct.pack(">HH", words[0], words[1]))[0]


def u32(words):
    return (words[0] << 16) | words[1]


def good(rr, what):
    if rr is None or rr.isError():
        fail("%s: %r" % (what, rr))
    return rr


def exc(rr, code, what):
    if not isinstance(rr, ExceptionResponse):
        fail("%s: expected exception %02d, got %r" % (what, code, rr))
    if rr.exception_code != code:
        fail("%s: exception %02d, expected %02d" % (what, rr.exception_code, code))
    ok("%s -> exception %02d" % (what, code))


def holding(c, addr, count):
    return good(c.read_holding_registers(addr, count, slave=UNIT), "read holding %d+%d" % (addr, count)).registers


def inputs(c, addr, count):
    return good(c.read_input_registers(addr, count, slave=UNIT), "read input %d+%d" % (addr, count)).registers


def generation(c):
    return u32(inputs(c, 8, 2))


def main():
    host, port = sys.argv[1], int(sys.argv[2])
    c = ModbusTcpClient(host, port=port, timeout=10, retries=0)
    if not c.connect():
        fail("connect %s:%d" % (host, port))

    # floats: fov, then the 123456.0 word-order check on eye.x
    g0 = generation(c)
    fov = 42.25 if w2f(holding(c, 18, 2)) != 42.25 else 43.25
    good(c.write_registers(18, f2w(fov), slave=UNIT), "write fov")
    if w2f(holding(c, 18, 2)) != fov:
        fail("fov reads %r" % w2f(holding(c, 18, 2)))
    ok("fov = %g" % fov)
    eye = holding(c, 0, 6)
    changes = 1 + 2 * (w2f(eye[0:2]) != 123456.0)
    good(c.write_registers(0, f2w(123456.0), slave=UNIT), "write eye.x")
    words = holding(c, 0, 2)
    if words != [0x47F1, 0x2000]:
        fail("eye.x = 123456.0 reads %04X %04X, expected 47F1 2000" % tuple(words))
    ok("eye.x = 123456.0 is 0x47F1 0x2000")
    good(c.write_registers(0, eye[0:2], slave=UNIT), "restore eye.x")
    g1 = generation(c)
    if g1 != g0 + changes:
        fail("generation %d after %d changes from %d" % (g1, changes, g0))
    ok("generation %d -> %d" % (g0, g1))

    # integers: size, colour, method; one FC16 over the camera is one generation
    good(c.write_register(45, 160, slave=UNIT), "write width")
    good(c.write_register(46, 120, slave=UNIT), "write height")
    good(c.write_registers(42, [10, 200, 30], slave=UNIT), "write colour")
    good(c.write_register(47, 2, slave=UNIT), "write method")
    h = holding(c, 42, 6)
    if h[:6] != [10, 200, 30, 160, 120, 2]:
        fail("registers 42..47 read %r" % h)
    ok("colour, size, method = %r" % h[:6])
    g2 = generation(c)
    cam = []
    for v in (0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0):
        cam += f2w(v)
    good(c.write_registers(0, cam, slave=UNIT), "write eye+target+up")
    if generation(c) != g2 + 1:
        fail("one FC16 over 0..17 moved the generation by %d" % (generation(c) - g2))
    ok("camera moved atomically (one generation)")

    # exceptions; none of them changes anything
    g3 = generation(c)
    before = holding(c, 0, 50)
    exc(c.mask_write_register(45, 0xFFFF, 0, slave=UNIT), 1, "FC22 mask write")
    exc(c.read_exception_status(slave=UNIT), 1, "FC07 read exception status")
    exc(c.readwrite_registers(read_address=0, read_count=1, write_address=45, write_registers=[1], slave=UNIT), 1, "FC23 read/write")
    exc(c.read_holding_registers(0, 51, slave=UNIT), 2, "read holding 0..50")
    exc(c.read_input_registers(16, 1, slave=UNIT), 2, "read input 16")
    exc(c.read_coils(1, 1, slave=UNIT), 2, "read coil 1")
    exc(c.write_register(100, 1, slave=UNIT), 2, "write holding 100")
    exc(c.write_register(18, 0x4248, slave=UNIT), 2, "FC06 to half of fov")
    exc(c.write_registers(19, [0x4248, 0], slave=UNIT), 2, "FC16 19..20 (two halves)")
    exc(c.write_registers(18, f2w(float("nan")), slave=UNIT), 3, "fov = NaN")
    exc(c.write_registers(18, f2w(200.0), slave=UNIT), 3, "fov = 200")
    exc(c.write_registers(12, f2w(0.0) + f2w(0.0) + f2w(0.0), slave=UNIT), 3, "up = 0")
    exc(c.write_register(45, 0, slave=UNIT), 3, "width = 0")
    exc(c.write_register(45, 20000, slave=UNIT), 3, "width = 20000")
    exc(c.write_register(47, 7, slave=UNIT), 3, "method = 7")
    exc(c.write_registers(42, [1, 2, 300], slave=UNIT), 3, "blue = 300 (red, green not applied)")
    if holding(c, 0, 50) != before or generation(c) != g3:
        fail("a refused write changed the scene")
    ok("refused writes changed nothing")

    # render now: the coil reads 1 until the frame is done
    ir = inputs(c, 0, 10)
    frames0 = u32(ir[1:3])
    good(c.write_coil(0, True, slave=UNIT), "write coil")
    t0 = time.monotonic()
    saw_busy = False
    while True:
        coil = good(c.read_coils(0, 1, slave=UNIT), "read coil").bits[0]
        busy = good(c.read_discrete_inputs(0, 1, slave=UNIT), "read busy").bits[0]
        saw_busy = saw_busy or busy
        if not coil:
            break
        if time.monotonic() - t0 > 60:
            fail("coil still 1 after 60 s")
        time.sleep(0.01)
    ir = inputs(c, 0, 14)
    frames1 = u32(ir[1:3])
    if frames1 != frames0 + 1:
        fail("frames rendered %d -> %d" % (frames0, frames1))
    if ir[0] != 0:
        fail("status %d after the render" % ir[0])
    if u32(ir[3:5]) == 0:
        fail("last render time 0")
    if ir[12] != 160 or ir[13] != 120 or u32(ir[10:12]) != generation(c):
        fail("last frame %dx%d gen %d" % (ir[12], ir[13], u32(ir[10:12])))
    ok("render: frames %d -> %d, %d us, busy seen %s, workers %d, clients %d"
       % (frames0, frames1, u32(ir[3:5]), saw_busy, ir[6], ir[7]))
    c.close()
    print("PASS", flush=True)


if __name__ == "__main__":
    main()
