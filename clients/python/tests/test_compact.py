"""Compact frames (Session(compact=True), the default) against the real server: a scene whose pedestrians come
and go, with a refused update on the way, gets the same answers, byte for byte, as the same session sent as full
frames, in fewer request bytes; its roster is reset as it fills with agents gone (pedcast_client/_roster.py)."""

from __future__ import annotations

import math
from typing import Any

import pytest

import pedcast_client as pc
from pedcast_client import _roster
from pedcast_client.proto import predictor_pb2 as pb

TICKS = 150
BAD_TICK = 51  # a forecast tick (k % 4 == 3) at which pedestrian 17 joins (k % 3 == 0): its plan is refused


def churn() -> list[dict[str, Any]]:
    """10 Hz frames of pedestrians that come and go: pedestrian j walks from tick 3j for 20 ticks (about 7 in view
    at once, one more every 0.3 s), with a vehicle driving by throughout."""
    frames = []
    for k in range(TICKS):
        t = round(0.1 * (k + 1), 6)
        agents = []
        for j in range(k // 3 - 6, k // 3 + 1):
            if j < 0 or not 3 * j <= k < 3 * j + 20:
                continue
            a, s = 0.9 * j, (k - 3 * j) * 0.13
            agents.append({"id": f"walker-{j}", "type": "pedestrian", "x": round(2.0 * (j % 5) + s * math.cos(a), 4),
                           "y": round(-1.5 * (j % 3) + s * math.sin(a), 4)})
        agents.append({"id": "car", "type": "vehicle", "x": round(-30 + 0.8 * k, 4), "y": 12.0})
        frames.append({"t": t, "agents": agents})
    return frames


def run(client: pc.Client, compact: bool) -> tuple[list[tuple[str, float, bytes]], pc.Session]:
    bad_plan = {"id": "car", "path": [[math.nan, 0.0]] * 12}
    answers = []
    with client.session(model="linear", num_samples=4, seed=7, compact=compact) as s:
        for k, f in enumerate(churn()):
            ask = k % 4 == 3
            got = s.tick({"x": f}, forecast=ask, plans={"x": [bad_plan]} if k == BAD_TICK else None)
            for sid in sorted(got):
                a = got[sid]
                raw = a.forecast.raw.SerializeToString() if a.forecast is not None else b""
                answers.append((a.kind, a.t, raw if a.error is None else a.error.reason.encode()))
    return answers, s


def test_compact_frames_answer_what_full_frames_answer_in_fewer_bytes(client: pc.Client) -> None:
    full, fs = run(client, compact=False)
    compact, cs = run(client, compact=True)
    assert fs.compact_frames == 0 and fs.full_frames == TICKS
    assert cs.compact_frames >= TICKS - 2, (cs.compact_frames, cs.full_frames)
    assert cs.roster_resets >= 2, "one after the refused update, one as the roster filled with walkers gone"
    kinds = [k for k, _, _ in full]
    assert kinds.count("forecast") > 20 and kinds.count("error") == 1, kinds
    assert full[kinds.index("error")][2] == b"invalid_plan"
    assert compact == full
    assert cs.bytes_sent < 0.8 * fs.bytes_sent, (cs.bytes_sent, fs.bytes_sent)


def test_a_roster_is_reset_when_agents_gone_would_outnumber_those_in_view() -> None:
    r = _roster.Roster()
    seen = 0
    for k in range(200):
        frame = pb.Frame(t=k, agents=[pb.Agent(id=f"p{k + i}", type=pb.AGENT_TYPE_PEDESTRIAN, x=1.0, y=2.0) for i in range(4)])
        c, steady, added = r.spell(frame)
        assert steady < frame.ByteSize()
        if k == 0:  # every agent new: their entries make it larger than the full frame, once
            assert c.ByteSize() >= frame.ByteSize()
        elif not c.roster_reset:
            assert c.ByteSize() < frame.ByteSize()
        r.take(c, added)
        seen += c.roster_reset
        assert len(r) <= 2 * 4 + _roster.RESET_SLACK
        names = [(e.id, e.type) for e in c.roster_add]
        assert [r.index[(a.id, a.type)] for a in frame.agents] == list(c.agents) and len(set(names)) == len(names)
    assert seen >= 8  # one new agent a frame: a reset every 21 frames (to 4, then 4 + 21 > 2 × 4 + 16)
    r.lost = True
    c, _, added = r.spell(frame)
    assert c.roster_reset and len(c.roster_add) == 4


@pytest.mark.parametrize("bad", [{"x": math.inf}, {"x": 2e5}, {"type": "ghost"}, {"id": "p1"}])
def test_a_frame_the_server_refuses_for_certain_goes_full(bad: dict[str, Any]) -> None:
    agents = [{"id": "p0", "type": "pedestrian", "x": 0.0, "y": 0.0}, dict({"id": "p1", "type": "pedestrian", "x": 1.0, "y": 1.0})]
    assert _roster.sendable(pc._convert.frame({"t": 1.0, "agents": agents}), 0.5)
    assert not _roster.sendable(pc._convert.frame({"t": 1.0, "agents": agents}), 1.0)
    agents[0] = dict(agents[0], **bad)
    assert not _roster.sendable(pc._convert.frame({"t": 1.0, "agents": agents}), None)


def pipelined(client: pc.Client, compact: bool, bad: int) -> list[tuple[int, str, bytes]]:
    """Every tick asks a forecast and goes out before the answers of the one before are read; tick `bad`, at which
    a walker joins the roster, carries a plan under a pedestrian's id, which only the server can refuse."""
    frames = churn()
    joining = {a["id"] for a in frames[bad]["agents"]} - {a["id"] for a in frames[bad - 1]["agents"]}
    answers = []
    with client.session(model="linear", num_samples=4, seed=7, compact=compact) as s:
        before = None
        for k, f in enumerate(frames):
            plan = {"id": joining.pop(), "path": [[0.0, 0.0]] * 12} if k == bad else None
            ticket = s.send_tick({"x": f}, forecast=True, plans={"x": [plan]} if plan else None)
            if before is not None:
                answers.append((before[0], *said(s.collect(before[1])["x"])))
            before = (k, ticket)
        answers.append((before[0], *said(s.collect(before[1])["x"])))
    return answers


def said(a: pc.SceneAnswer) -> tuple[str, bytes]:
    """An answer's kind and what it says: a forecast's bytes, an error's reason."""
    if a.forecast is not None:
        return a.kind, a.forecast.raw.SerializeToString()
    return a.kind, a.error.reason.encode() if a.error is not None else b""


def test_a_pipelined_frame_after_a_refused_roster_change_is_refused_not_misread(client: pc.Client) -> None:
    """The update at `bad` adds a walker to the roster and is refused; the next tick, already sent, names the walker
    by an index the server's roster never took. Its roster_version tells: it is refused (roster_mismatch), the
    client resets its roster, and once the two missing frames are out of the window the forecasts are those of full
    frames again, byte for byte."""
    bad = 51
    full = pipelined(client, compact=False, bad=bad)
    compact = pipelined(client, compact=True, bad=bad)
    assert full[bad][1:] == ("error", b"invalid_plan") == compact[bad][1:]
    assert full[bad + 1][1] == "forecast"
    assert compact[bad + 1][1:] == ("error", b"roster_mismatch"), compact[bad + 1]
    assert compact[:bad] == full[:bad]
    # t = 0.1 (k + 1): the frames of ticks bad and bad + 1 leave the 2.8 s window from tick bad + 30 on
    assert compact[bad + 30:] == full[bad + 30:]
    assert all(kind == "forecast" for _, kind, _ in compact[bad + 2:])
