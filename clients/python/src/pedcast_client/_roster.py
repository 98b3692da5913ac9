"""Compact frames (SceneUpdate.compact): the client's copy of one scene's roster on the server.

A CompactFrame names each agent by its index in the scene's roster, which the session builds from `roster_add`
(id and type, sent once) and empties on `roster_reset`; a new session, or a scene new to it, starts empty
(proto/pedcast/v1/predictor.proto). `Roster` mirrors it, and spells a frame compactly against it:

- agents not yet in it are appended (`roster_add`) in the frame's order, then every agent goes as its index and x, y;
- when the roster would hold more than twice the frame's agents plus `RESET_SLACK` (agents that came and went), the
  frame resets it (`roster_reset`) and adds only its own agents. The roster counts in the session's bytes
  (`--session-max-bytes`, per entry about what an agent of a held frame costs), so it never holds more than about
  two frames' agents plus 16, against the 2.8 s of frames (8 at 2.5 Hz, 29 at 10 Hz) the scene holds anyway;
- an update the server refused leaves its roster as it was, so after an error for the scene the client no longer
  knows it (`lost`): its next compact frame resets it;
- every compact frame carries the roster's version (`roster_version`, one more for each frame that changes it), so
  that a frame sent before the client learnt of a refused update is refused too (`roster_mismatch`), rather than
  read against a roster the server never took.

`sendable` is the part of the server's frame rules a client can check for certain: a frame that breaks one goes as
a full frame (the server refuses it with its paths, and no roster change rides on a refused update).
"""

from __future__ import annotations

import math

from .proto import predictor_pb2 as pb

RESET_SLACK = 16
_COORD_LIMIT_M = 1e5  # src/validate/limits.rs
_TIME_LIMIT_S = 1e10  # src/validate/rules.rs
_TYPES = frozenset(v for v in pb.AgentType.values() if v != pb.AGENT_TYPE_UNSPECIFIED)


def _varint_len(n: int) -> int:
    size = 1
    while n >= 0x80:
        n >>= 7
        size += 1
    return size


def sendable(frame: pb.Frame, prev_t: float | None) -> bool:
    """Whether `frame` passes the server's rules of a frame that a client can check: finite numbers in range,
    times increasing after `prev_t`, known agent types, ids unique in the frame."""
    t = frame.t
    if not math.isfinite(t) or abs(t) > _TIME_LIMIT_S or (prev_t is not None and t <= prev_t):
        return False
    ids = set()
    for a in frame.agents:
        if not (math.isfinite(a.x) and math.isfinite(a.y)) or abs(a.x) > _COORD_LIMIT_M or abs(a.y) > _COORD_LIMIT_M:
            return False
        if a.type not in _TYPES or a.id in ids:
            return False
        ids.add(a.id)
    return True


class Roster:
    """One scene's roster as the server holds it: (agent id, type) -> index."""

    def __init__(self) -> None:
        self.index: dict[tuple[str, int], int] = {}
        self.version = 0  # of the roster as this client made it: CompactFrame.roster_version
        self.lost = False  # an update may have been refused: the next compact frame resets the roster

    def __len__(self) -> int:
        return len(self.index)

    def spell(self, frame: pb.Frame) -> tuple[pb.CompactFrame, int, dict[tuple[str, int], int]]:
        """`frame` as a CompactFrame against this roster, without changing it; with the size the compact frame has
        without its roster entries (`roster_add`, `roster_reset`: what it costs once the agents are known), and the
        entries it adds (to `take` once it is sent)."""
        keys = [(a.id, a.type) for a in frame.agents]
        new = {k for k in keys if k not in self.index}
        reset = self.lost or len(self.index) + len(new) > 2 * len(keys) + RESET_SLACK
        table = {} if reset else self.index
        c = pb.CompactFrame(t=frame.t, roster_reset=reset)
        added: dict[tuple[str, int], int] = {}
        once = 2 if reset else 0  # the roster_reset field
        for a, k in zip(frame.agents, keys, strict=True):
            i = table.get(k)
            if i is None:
                i = added.get(k)
            if i is None:
                i = added[k] = len(table) + len(added)
                entry = c.roster_add.add(id=a.id, type=a.type)
                once += 1 + _varint_len(entry.ByteSize()) + entry.ByteSize()
            c.agents.append(i)
            c.xy.extend((a.x, a.y))
        changes = reset or bool(added)
        c.roster_version = self.version + changes
        return c, c.ByteSize() - once, added

    def take(self, compact: pb.CompactFrame, added: dict[tuple[str, int], int]) -> None:
        """`compact` (from `spell`) was sent: the server's roster is now what it leaves."""
        if compact.roster_reset:
            self.index = dict(added)
        else:
            self.index.update(added)
        self.version = compact.roster_version
        self.lost = False
