"""A bus of Feetech STS3215 servos on a pseudo-terminal, for tests without hardware.

LeRobot's ``SerialMotorsBus`` (through rustypot) opens ``port`` as it would open a USB adapter
and speaks the Feetech protocol (v1) to it; a thread here answers as the servos would:
PING, READ, WRITE, SYNC READ and SYNC WRITE on a 256-byte register table per servo, the
register layout taken from rustypot's own STS3215 definition. A goal position written is
reached at once (the present position follows it), and every goal is kept in ``goals`` (raw
ticks) so a test can check what the robot was told.
"""

from __future__ import annotations

import os
import select
import threading
import tty

import rustypot

PING, READ, WRITE, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x82, 0x83
BROADCAST = 0xFE


def _checksum(body: bytes) -> int:
    return (~sum(body)) & 0xFF


class FakeFeetechBus:
    def __init__(self, ids, present_raw: dict[int, int] | None = None, calibration: dict[int, tuple[int, int, int]] | None = None):
        """``ids``: servo ids; ``present_raw``: start positions (ticks, default 2047);
        ``calibration``: ``{id: (homing_offset, range_min, range_max)}`` already in the servos."""
        self.model_number, self.definition = rustypot.find_model("sts3215")
        self.reg = {name: self.definition.register(name) for name in
                    ("model_number", "firmware_major_version", "firmware_minor_version", "id", "min_position_limit",
                     "max_position_limit", "homing_offset", "goal_position", "present_position")}  # fmt: skip
        self.mem = {i: bytearray(256) for i in ids}
        self.goals: dict[int, list[int]] = {i: [] for i in ids}
        self.lock = threading.Lock()
        for i in ids:
            self._put(i, "model_number", self.model_number)
            self._put(i, "firmware_major_version", 3)
            self._put(i, "firmware_minor_version", 10)
            self._put(i, "id", i)
            self._put(i, "max_position_limit", 4095)
            self._put(i, "present_position", (present_raw or {}).get(i, 2047))
            if calibration and i in calibration:
                offset, lo, hi = calibration[i]
                self._put(i, "homing_offset", abs(offset) | ((1 << 11) if offset < 0 else 0))
                self._put(i, "min_position_limit", lo)
                self._put(i, "max_position_limit", hi)
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        self._slave = slave
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="fake-feetech", daemon=True)
        self._thread.start()

    # -- register table
    def _put(self, i: int, name: str, value: int) -> None:
        r = self.reg[name]
        self.mem[i][r.addr:r.addr + r.size] = int(value).to_bytes(r.size, "little")

    def get(self, i: int, name: str) -> int:
        r = self.reg[name]
        with self.lock:
            return int.from_bytes(self.mem[i][r.addr:r.addr + r.size], "little")

    def _write(self, i: int, addr: int, data: bytes) -> None:
        self.mem[i][addr:addr + len(data)] = data
        g = self.reg["goal_position"]
        if addr <= g.addr < addr + len(data):
            raw = int.from_bytes(self.mem[i][g.addr:g.addr + 2], "little")
            self.goals[i].append(raw)
            self.mem[i][self.reg["present_position"].addr:self.reg["present_position"].addr + 2] = raw.to_bytes(2, "little")

    # -- the wire
    def _status(self, i: int, params: bytes = b"") -> bytes:
        body = bytes([i, len(params) + 2, 0]) + params
        return b"\xff\xff" + body + bytes([_checksum(body)])

    def _handle(self, i: int, instr: int, params: bytes) -> bytes:
        with self.lock:
            if instr == PING:
                if i == BROADCAST:
                    return b"".join(self._status(j) for j in self.mem)
                return self._status(i) if i in self.mem else b""
            if instr == READ and i in self.mem:
                addr, n = params[0], params[1]
                return self._status(i, bytes(self.mem[i][addr:addr + n]))
            if instr == WRITE and i in self.mem:
                self._write(i, params[0], params[1:])
                return self._status(i)
            if instr == SYNC_READ:
                addr, n = params[0], params[1]
                return b"".join(self._status(j, bytes(self.mem[j][addr:addr + n])) for j in params[2:] if j in self.mem)
            if instr == SYNC_WRITE:
                addr, n = params[0], params[1]
                rest = params[2:]
                for k in range(0, len(rest), n + 1):
                    j = rest[k]
                    if j in self.mem:
                        self._write(j, addr, rest[k + 1:k + 1 + n])
                return b""
            return self._status(i) if i in self.mem else b""

    def _serve(self) -> None:
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.05)
            if not ready:
                continue
            try:
                buf += os.read(self._master, 4096)
            except OSError:
                return
            while True:
                start = buf.find(b"\xff\xff")
                if start < 0:
                    buf = b""
                    break
                buf = buf[start:]
                if len(buf) < 4:
                    break
                i, length = buf[2], buf[3]
                if len(buf) < 4 + length:
                    break
                packet = buf[:4 + length]
                buf = buf[4 + length:]
                if _checksum(packet[2:-1]) != packet[-1]:
                    continue
                reply = self._handle(i, packet[4], packet[5:-1])
                if reply:
                    os.write(self._master, reply)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self._master)
        os.close(self._slave)
