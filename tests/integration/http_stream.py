#!/usr/bin/python3
"""http_stream.py HOST HTTP_PORT MODBUS_PORT N - the stream's latency after a
Modbus write, as a panel sees it.

Opens /stream.mjpg (HTTP/1.0: the parts come unchunked), takes the first
part (it must come at once), then N times writes a new fov through
pymodbus (Debian python3-pymodbus: the holding registers 18-19, a float
high word first) and times, from just before the write, the arrival of
the first part whose X-Scene-Generation is the write's.  Prints each
latency and "median MS max MS"; exits 1 with "FAIL: why" on a part that
is not a JPEG, a generation that goes back, or a part that never comes.
Run by tests/integration/test_http.c.
"""
import logging
import socket
import struct
import sys
import time

from pymodbus.client import ModbusTcpClient

logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


def fail(msg):
    print("FAIL: " + msg, flush=True)
    sys.exit(1)


class Stream:
    def __init__(self, host, port):
        self.s = socket.create_connection((host, port), timeout=5)
        self.s.sendall(b"GET /stream.mjpg HTTP/1.0\r\nHost: x\r\n\r\n")
        self.buf = b""
        head = self.until(b"\r\n\r\n")
        if not head.startswith(b"HTTP/1.") or b" 200 " not in head.split(b"\r\n")[0]:
            fail("stream reply: %r" % head[:80])
        if b"multipart/x-mixed-replace" not in head:
            fail("stream content type: %r" % head)

    def until(self, sep):
        while sep not in self.buf:
            d = self.s.recv(65536)
            if not d:
                fail("stream closed")
            self.buf += d
        i = self.buf.index(sep) + len(sep)
        out, self.buf = self.buf[:i], self.buf[i:]
        return out

    def take(self, n):
        while len(self.buf) < n:
            d = self.s.recv(65536)
            if not d:
                fail("stream closed in a part")
            self.buf += d
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def part(self):
        """(generation, jpeg bytes) of the next part."""
        head = self.until(b"\r\n\r\n").decode("ascii", "replace")
        fields = {}
        for line in head.split("\r\n"):
            if ":" in line:
                k, v = line.split(":", 1)
                fields[k.strip().lower()] = v.strip()
        if "--btframe" not in head or "content-length" not in fields:
            fail("part head: %r" % head)
        body = self.take(int(fields["content-length"]))
        self.take(2)
        if body[:2] != b"\xff\xd8":
            fail("a part that is not a JPEG")
        return int(fields.get("x-scene-generation", "0")), body


def main():
    host, hport, mport, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    t0 = time.monotonic()
    st = Stream(host, hport)
    gen, _ = st.part()
    first = (time.monotonic() - t0) * 1000
    print("first part %.1f ms (generation %d)" % (first, gen), flush=True)
    mb = ModbusTcpClient(host, port=mport, timeout=5)
    if not mb.connect():
        fail("modbus connect")
    lat = []
    for i in range(n):
        fov = 40.0 + (i % 10)
        if i and fov == 40.0 + ((i - 1) % 10):
            fov += 0.5
        hi, lo = struct.unpack(">HH", struct.pack(">f", fov))
        t = time.monotonic()
        rr = mb.write_registers(18, [hi, lo], slave=1)
        if rr.isError():
            fail("write %d: %s" % (i, rr))
        want = gen + 1
        st.s.settimeout(2)
        while gen < want:
            g, _ = st.part()
            if g < gen:
                fail("generation went back: %d after %d" % (g, gen))
            gen = g
        lat.append((time.monotonic() - t) * 1000)
    lat.sort()
    print("latencies ms: " + " ".join("%.1f" % x for x in lat))
    print("median %.1f max %.1f" % (lat[len(lat) // 2], lat[-1]), flush=True)
    mb.close()


main()
