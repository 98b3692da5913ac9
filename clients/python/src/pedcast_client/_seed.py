"""The seed a session derives for each forecast, as the server does (src/predict/session.rs, `seed_for`).

A client needs it to reproduce a session forecast with `Predict` (same frames, same seed: the same bytes), or to
check that a resumed session answers what the first one would have.
"""

from __future__ import annotations

import struct

_MASK = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    z = (x + 0x9E3779B97F4A7C15) & _MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def seed_for(base: int, scene_id: str, t0: float) -> int:
    """SplitMix64(base XOR FNV-1a-64(scene_id's UTF-8 bytes) XOR the IEEE 754 bits of t0): the seed of the forecast
    of `scene_id` at `t0` in a session with base seed `base` and seed_policy "per_forecast". It depends on nothing
    else (not the session, not the replica), which is what makes a replay or a resume answer the same."""
    h = 0xCBF29CE484222325
    for byte in scene_id.encode("utf-8"):
        h = ((h ^ byte) * 0x100000001B3) & _MASK
    (bits,) = struct.unpack("<Q", struct.pack("<d", float(t0)))
    return _splitmix64((base & _MASK) ^ h ^ bits)
