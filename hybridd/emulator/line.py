"""The serial line as the devices see it: pacing at the baud rate, and line noise.

Pseudo-terminals move bytes instantly at any baud rate, so an emulator must
pace itself: a record cannot start before the previous one has left, and its
last byte leaves `len * 10 / baud` seconds after its first (8N1). Writing a
record when its last byte would have left makes the host's arrival stamps
behave as on a real line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybridd.protocols.serial_line import byte_ns


class Line:
    """When each write would start and end on a line of a given baud rate."""

    def __init__(self, baudrate: int) -> None:
        self.baudrate = baudrate
        self.byte_ns = byte_ns(baudrate)
        self.free_at_ns = 0

    def schedule(self, t_ready_ns: int, n_bytes: int) -> tuple[int, int]:
        """(first byte, last byte) times of `n_bytes` handed to the UART at `t_ready_ns`."""
        start = max(t_ready_ns, self.free_at_ns)
        end = start + n_bytes * self.byte_ns
        self.free_at_ns = end
        return start, end

    def reset(self) -> None:
        self.free_at_ns = 0


@dataclass(frozen=True, slots=True)
class LineNoise:
    """Per-byte probabilities of corruption on the device-to-host direction.

    `insert`: a burst of 1 to 8 random bytes before a byte; `drop`: the byte
    is lost; `flip`: one random bit of the byte is inverted.
    """

    insert: float = 0.0
    drop: float = 0.0
    flip: float = 0.0

    @property
    def active(self) -> bool:
        return self.insert > 0 or self.drop > 0 or self.flip > 0

    def apply(self, data: bytes, rng: np.random.Generator) -> tuple[bytes, bool]:
        """The bytes as received, and whether anything was changed."""
        if not self.active or not data:
            return data, False
        n = len(data)
        u = rng.random((n, 3))
        if not (
            (u[:, 0] < self.insert).any()
            or (u[:, 1] < self.drop).any()
            or (u[:, 2] < self.flip).any()
        ):
            return data, False
        out = bytearray()
        for i, b in enumerate(data):
            if u[i, 0] < self.insert:
                out += rng.integers(0, 256, size=int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
            if u[i, 1] < self.drop:
                continue
            if u[i, 2] < self.flip:
                b ^= 1 << int(rng.integers(0, 8))
            out.append(b)
        return bytes(out), True
