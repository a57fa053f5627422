"""Ground truth written beside the emulated devices, on the host's clock.

JSON lines, one event a line, every time in host monotonic nanoseconds (the
same clock the daemon stamps arrivals with, shared by every process on the
machine). Poses are `[x, y, z, qw, qx, qy, qz]` in metres, world frame
unless named otherwise. Event types:

- `header`: the scenario, the site (`T_world_beacon`, the true
  `X_fixture_refrx`, PT geometry), each device's clock and noise settings;
- `pose`: every body part's true world pose at a regular rate;
- `laser`: one per cycle sent: `seq`, `t_us`, epoch `t_ns`, PT status,
  true PT positions (beacon frame) and the noisy ones that were sent, when
  its last byte leaves the line (`t_write_ns`);
- `magnetic`: one per record sent: address, measurement `t_ns`, the true
  `T_transmitter_rx` pose (`pose_tx`) and the noisy one sent
  (`sent_pose_tx`), `t_write_ns`;
- `corrupted: true` on a laser or magnetic event marks a record that line
  noise changed on the wire;
- `device`: plug, unplug, start and stop events.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO

import numpy as np
from scipy.spatial.transform import Rotation


def pose7_stack(T: np.ndarray) -> list[list[float]]:
    """`[x, y, z, qw, qx, qy, qz]` of each of a stack of 4x4 transforms, rounded to 1e-9: one
    rotation conversion for all (the real-time emulator writes hundreds a second; a scipy call
    each cost 0.2 ms)."""
    T = np.asarray(T, float).reshape(-1, 4, 4)
    if not len(T):
        return []
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat(canonical=True, scalar_first=True)
    rows = np.concatenate([T[:, :3, 3], q], axis=1)
    return [[round(float(v), 9) for v in row] for row in rows]


def matrix(T: np.ndarray) -> list[list[float]]:
    return [[round(float(v), 12) for v in row] for row in T]


class TruthWriter:
    """Appends ground-truth events to a JSON-lines file (or discards them)."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = Path(path) if path else None
        self._fh: IO[str] | None = open(self.path, "w", buffering=1 << 16) if self.path else None  # noqa: SIM115

    def write(self, event: dict[str, object]) -> None:
        if self._fh is not None:
            self._fh.write(json.dumps(event, separators=(",", ":")))
            self._fh.write("\n")

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_truth(path: str | Path) -> list[dict[str, object]]:
    """Every event of a ground-truth file, in file order."""
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]
