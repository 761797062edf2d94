"""Helpers of the simulator tests: read a bag, message stamps, image arrays."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from bevrender_ros.sim.bagwriter import TYPESTORE

# Small maps keep the tests fast; the default map stays 700 m.
SMALL_MAP_M = 400.0


def read_bag(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """All messages of a bag: topic -> [(log time ns, message)], in log-time order."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def stamp_ns(msg: Any) -> int:
    """Header stamp of a message in nanoseconds."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def image_array(msg: Any) -> np.ndarray:
    """rgb8 Image message -> (H, W, 3) uint8."""
    return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, 3)
