"""What a session client knows, whatever carries its messages: the scenes it retains to resume elsewhere, the
forecasts asked and not answered, each scene's roster, and which tick each answer belongs to. `SessionCore` builds
every message a session sends and reads every answer, with no I/O; `Session` (_session, on a thread-backed
`Channel`) and `AsyncSession` (_aio_session, on `grpc.aio`) only send and receive them.

A session lives on one replica. When its stream breaks (a transport failure, UNAVAILABLE from a draining server,
DEADLINE_EXCEEDED at the session's lifetime), the client does what examples/fleet_session.rs documents: it opens a
new session through the same address with the same options and the same base seed (the one SessionOpened echoed),
and sends each scene's retained frames, from the last one at or before (its oldest unanswered forecast's t0 − 2.8 s)
on, split so that each unanswered forecast is asked again at its own t0. Seeds derive from the scene and t0
(`seed_for`), so the answers are those the first session would have given. It retains exactly those frames. A
forecast without an answer `retry_for` seconds after the break is lost (LostError).

Compact frames (`compact=True`, the default): a scene's frame goes as a CompactFrame, its agents named by their
index in the scene's roster on the server, when that spelling is smaller than the full frame once its agents are in
the roster (a new agent's id and type go once, in `roster_add`); `_roster.py` says when the roster is reset. The
retained frames are full frames, and a resume resends them as such: the new session's rosters start empty, and so
do this client's copies of them.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import grpc

from . import _convert as cv
from ._errors import LostError, PedcastError
from ._roster import Roster, sendable
from ._transport import retryable
from .proto import predictor_pb2 as pb

HISTORY_S = 2.8  # what a forecast reads: t0 − 2.8 s … t0 (and the frame at or before t0 − 2.8 s)
_SEED_POLICIES = {"per_forecast": pb.SEED_POLICY_PER_FORECAST, "fixed": pb.SEED_POLICY_FIXED}
# Codes with which the server refuses the session itself (bad options, no such model, no key): a new session would
# be refused the same. Every other end is resumed (a balancer whose upstream vanished may even end the stream
# UNKNOWN, "missing grpc-status trailer"); resuming does no harm, the answers are the same.
_FINAL = {grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.NOT_FOUND, grpc.StatusCode.UNAUTHENTICATED,
          grpc.StatusCode.PERMISSION_DENIED, grpc.StatusCode.UNIMPLEMENTED, grpc.StatusCode.OUT_OF_RANGE,
          grpc.StatusCode.FAILED_PRECONDITION}


def resumable(err: grpc.RpcError) -> bool:
    """Whether a session that ended with `err` is resumed on a new one (see _FINAL)."""
    return retryable(err) or err.code() not in _FINAL


@dataclass(frozen=True)
class WarmingUp:
    """A forecast asked before the scene held enough history: what it holds and what it needs (2.8 s)."""

    history_s: float
    needed_s: float


@dataclass(frozen=True)
class SceneAnswer:
    """What the server answered for one scene in one tick: a forecast (at t0 = `t`), warming_up, an error (the
    scene's own: the session goes on), and/or `ended` ("ended" when asked, "idle" when the server let it go)."""

    scene_id: str
    t: float
    forecast: cv.Forecast | None = None
    warming_up: WarmingUp | None = None
    error: PedcastError | None = None
    ended: str | None = None

    @property
    def kind(self) -> str:
        """"forecast", "warming_up", "error" or "ended" (a forecast answered and the scene ended in one tick:
        "forecast")."""
        for k in ("forecast", "warming_up", "error", "ended"):
            if getattr(self, k) is not None:
                return k
        return "none"


@dataclass(frozen=True)
class ModeScores:
    """Online scores of the modes (with output modes): best-of-k ADE/FDE, miss rate and AV2's brier-minFDE."""

    scored: int
    min_ade: float
    min_fde: float
    miss_rate: float
    brier_min_fde: float


@dataclass(frozen=True)
class ConflictScores:
    """Online scores of the conflicts (with output conflicts): each answered probability against whether the
    pedestrian's true path came inside the vehicle's footprint around its true path; the Brier of always predicting
    `observed_rate` is observed_rate * (1 - observed_rate)."""

    scored: int
    brier: float
    observed_rate: float
    mean_predicted: float


@dataclass(frozen=True)
class ModelScores:
    """One model's forecasts of this session scored against the frames that followed them (`pedcast eval`'s
    definitions): `scored` pedestrian forecasts, `unscored` by reason, the means over the scored ones."""

    model: str
    scored: int
    unscored: dict[str, int]
    min_ade: float
    min_fde: float
    mean_ade: float
    miss_rate: float
    coverage_90: float
    modes: ModeScores | None
    conflicts: ConflictScores | None = None


@dataclass(frozen=True)
class SessionStats:
    """The session's online scores (StatsRequest): per model by name, and the forecasts still waiting for the frames
    of their horizon (`pending`, holding `pending_bytes` of the session's bytes). After a resume they are the new
    session's: scores are kept per session, on its replica."""

    models: dict[str, ModelScores]
    pending: int
    pending_bytes: int
    raw: pb.SessionStats = field(repr=False, compare=False)

    @classmethod
    def from_pb(cls, s: pb.SessionStats) -> SessionStats:
        models = {}
        for m in s.models:
            modes = None
            if m.HasField("modes"):
                modes = ModeScores(m.modes.scored, m.modes.min_ade, m.modes.min_fde, m.modes.miss_rate, m.modes.brier_min_fde)
            conflicts = None
            if m.HasField("conflicts"):
                c = m.conflicts
                conflicts = ConflictScores(c.scored, c.brier, c.observed_rate, c.mean_predicted)
            models[m.model] = ModelScores(m.model, m.scored, dict(m.unscored), m.min_ade, m.min_fde, m.mean_ade,
                                          m.miss_rate, m.coverage_90, modes, conflicts)
        return cls(models, s.pending, s.pending_bytes, s)


@dataclass
class _Ask:
    ticket: int
    plans: list[pb.Plan]
    alternatives: pb.Alternatives | None = None


@dataclass
class _Scene:
    """What this client retains of a scene to resume it elsewhere: the frames a forecast still unanswered (or the
    next one) reads, each with the tick that sent it, and the forecasts asked and not answered, by t0."""

    frames: list[tuple[pb.Frame, int]] = field(default_factory=list)
    asks: OrderedDict[float, _Ask] = field(default_factory=OrderedDict)
    ending: int | None = None  # the tick whose end_scenes named it, until `ended` is answered

    def last_t(self) -> float | None:
        return self.frames[-1][0].t if self.frames else None

    def prune(self) -> None:
        """Drops the frames no forecast can read any more: before the last one at or before (the oldest
        unanswered forecast's t0, else the last frame's t) − 2.8 s."""
        if not self.frames:
            return
        ref = min(self.asks) if self.asks else self.frames[-1][0].t
        first = ref - HISTORY_S + 1e-4
        start = 0
        for i, (f, _) in enumerate(self.frames):
            if f.t <= first:
                start = i
            else:
                break
        if start:
            del self.frames[:start]


class SessionCore:
    """A session's state and messages, without I/O (see the module's text). The drivers call `open_messages` to
    (re)open, `on_opened` with each SessionOpened, `tick_message` and `stats_message` to send, `collecting`,
    `collected` and `take_results` around a collect, `on_response` with each answer, `refused` when a call fails,
    and `lost` when no session can be opened again in time.

    `opened` is the server's SessionOpened (model, base seed, bounds); `seed` the base seed every resume reuses.
    `resumes` counts the sessions opened after a break, `duplicates` the answers had twice (ignored).
    `bytes_sent` counts the request bytes sent (every SessionRequest's encoded size, resumes included), and
    `compact_frames` / `full_frames` the frames sent each way (`compact=False`: full frames only), `roster_resets`
    the compact frames that reset their scene's roster. `late` holds answers not tied to a forecast asked (an
    update without forecast that broke a rule, a scene gone idle) that came while the tick they would join had
    already its answer for that scene."""

    def __init__(self, *, model: str | None, num_samples: int | None, seed: int | None, seed_policy: str,
                 output: cv.OutputLike, online_scoring: bool | None, compact: bool) -> None:
        if seed_policy not in _SEED_POLICIES:
            raise ValueError(f"seed_policy {seed_policy!r}: one of {sorted(_SEED_POLICIES)}")
        self._open_msg = pb.SessionOpen(model=model or "", seed_policy=_SEED_POLICIES[seed_policy])
        if num_samples is not None:
            self._open_msg.num_samples = int(num_samples)
        if seed is not None:
            self._open_msg.seed = int(seed)
        out = cv.output_options(output)
        if out is not None:
            self._open_msg.output.CopyFrom(out)
        if online_scoring is not None:
            self._open_msg.online_scoring = online_scoring
        self.resumes = 0
        self.duplicates = 0
        self.compact = compact
        self.bytes_sent = 0
        self.compact_frames = 0
        self.full_frames = 0
        self.roster_resets = 0
        self._rosters: dict[str, Roster] = {}  # per scene, the server's roster as this client made it
        self.opened: pb.SessionOpened | None = None
        self._closed = False
        self._scenes: dict[str, _Scene] = {}
        self._tickets = 0
        self._expect: dict[int, int] = {}  # tick -> answers still due
        self._results: dict[int, dict[str, SceneAnswer]] = {}
        self._collecting: int | None = None
        self.late: list[SceneAnswer] = []
        self._stats_due = 0
        self._stats: list[SessionStats] = []

    @property
    def seed(self) -> int:
        """The base seed: the client's, or the one the server drew (SessionOpened.seed)."""
        assert self.opened is not None
        return self.opened.seed

    @property
    def model(self) -> str:
        assert self.opened is not None
        return self.opened.model

    # ------------------------------------------------------------------------------------------- opening

    def open_messages(self, *, resume: bool) -> list[pb.SessionRequest]:
        """What a new call sends first: `open`, and after a break the retained frames and the stats still due."""
        msgs = [pb.SessionRequest(open=self._open_msg)]
        if resume:
            self._rosters.clear()  # a new session holds no roster; the retained frames go as full frames
            msgs += self._resume_messages()
            msgs += [pb.SessionRequest(stats=pb.StatsRequest()) for _ in range(self._stats_due)]
        return [self._counted(m) for m in msgs]

    def on_opened(self, opened: pb.SessionOpened) -> str | None:
        """A call's SessionOpened: None when it is taken, else why the session cannot go on with it."""
        if self.opened is not None and opened.seed != self.opened.seed:
            return f"a resumed session opened with seed {opened.seed}, not {self.opened.seed}"
        self.opened = opened
        if not self._open_msg.HasField("seed"):
            self._open_msg.seed = opened.seed  # every resume reuses the base seed
        return None

    def refused(self, err: Any) -> PedcastError | None:
        """The error to raise when a call ended with `err` (an RpcError) that no new session would change (the
        session is then closed); None where the session is resumed."""
        if isinstance(err, grpc.RpcError) and not resumable(err):
            self._closed = True
            return PedcastError.from_rpc_error(err)
        return None

    def lost(self, retry_for: float, err: Any) -> LostError:
        """No session could be opened again within `retry_for`: every forecast unanswered is lost; closed."""
        lost = [(sid, t) for sid, s in self._scenes.items() for t in s.asks]
        self._closed = True
        return LostError(f"the session could not be opened again within {retry_for} s "
                         f"({len(lost)} forecast(s) unanswered): {err}", lost)

    def _resume_messages(self) -> list[pb.SessionRequest]:
        """Per scene one tick: its retained frames, in updates that end at each unanswered forecast's t0 (asking it
        again there), then the rest; and the scenes whose end is unanswered."""
        msgs = []
        ending = []
        for sid, scene in self._scenes.items():
            if scene.ending is not None:
                ending.append(sid)
            frames = [f for f, _ in scene.frames]
            updates, start = [], 0
            for t0, ask in scene.asks.items():
                end = next((i for i in range(start, len(frames)) if frames[i].t == t0), None)
                if end is None:  # asked on the frames already held: no frame to send with it
                    updates.append(pb.SceneUpdate(scene_id=sid, forecast=True, plans=ask.plans, alternatives=ask.alternatives))
                    continue
                updates.append(pb.SceneUpdate(scene_id=sid, frames=frames[start:end + 1], forecast=True, plans=ask.plans,
                                              alternatives=ask.alternatives))
                start = end + 1
            if start < len(frames):
                updates.append(pb.SceneUpdate(scene_id=sid, frames=frames[start:]))
            if updates:
                msgs.append(pb.SessionRequest(tick=pb.SessionTick(scenes=updates)))
        if ending:
            msgs.append(pb.SessionRequest(tick=pb.SessionTick(end_scenes=ending)))
        return msgs

    # ------------------------------------------------------------------------------------------- ticks

    def _update(self, sid: str, fs: list[pb.Frame], prev_t: float | None, forecast: bool, live: bool) -> pb.SceneUpdate:
        """The scene's update of `fs`: its last frame compact when that is smaller (see the module's text)."""
        upd = pb.SceneUpdate(scene_id=sid, frames=fs, forecast=forecast)
        if not live:  # not sent now: resumed, in full, with the retained frames
            return upd
        ts = [prev_t] + [f.t for f in fs]
        if not (self.compact and fs and all(sendable(f, t) for f, t in zip(fs, ts, strict=False))):
            self.full_frames += len(fs)
            return upd
        last = fs[-1]
        roster = self._rosters.setdefault(sid, Roster())
        c, steady, added = roster.spell(last)
        if steady >= last.ByteSize():
            self.full_frames += len(fs)
            return upd
        roster.take(c, added)
        self.roster_resets += c.roster_reset
        del upd.frames[-1]
        upd.compact.CopyFrom(c)
        self.full_frames += len(fs) - 1
        self.compact_frames += 1
        return upd

    def tick_message(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str], plans: Mapping[str, Iterable[Any]] | None,
                     end_scenes: Iterable[str], *, live: bool, alternatives: Mapping[str, Any] | None = None) -> tuple[int, pb.SessionRequest]:
        """One SessionTick (see `Session.send_tick`) and its ticket; `live`: it is sent now, on an open call (else
        it goes with the retained frames at the next resume, in full).

        `frames_by_scene` maps a scene id to a REST frame {"t", "agents": [...]} (or a list of them, or pb.Frame).
        `forecast` True asks a forecast of every scene of the tick, a set of ids of those scenes (an id without
        frames in this tick asks on the frames already held). `plans` are vehicles' plans per scene for its
        forecast (REST shape), `alternatives` other paths of one vehicle per scene for its forecast (REST shape, answered
        in the forecast's `alternatives`). `end_scenes` stops holding those scenes (each is answered `ended`)."""
        if self._closed:
            raise RuntimeError("the session is closed")
        self._tickets += 1
        ticket = self._tickets
        asked = set(frames_by_scene) if forecast is True else set(forecast or ())
        plans = plans or {}
        updates = []
        expect = 0
        for sid in list(frames_by_scene) + sorted(asked - set(frames_by_scene)):
            value = frames_by_scene.get(sid, ())
            fs = cv.frames(value if isinstance(value, (list, tuple)) else [value])
            scene = self._scenes.setdefault(sid, _Scene())
            prev_t = scene.last_t()
            scene.frames.extend((f, ticket) for f in fs)
            upd = self._update(sid, fs, prev_t, sid in asked, live)
            if sid in asked:
                t0 = fs[-1].t if fs else (scene.last_t() or 0.0)
                if t0 in scene.asks:
                    raise ValueError(f"scene {sid!r}: a forecast at t0 = {t0} is already waiting for its answer")
                ask_plans = [cv.plan(p) for p in plans.get(sid, ())]
                upd.plans.extend(ask_plans)
                ask_alternatives = cv.alternatives(alternatives[sid]) if alternatives and sid in alternatives else None
                if ask_alternatives is not None:
                    upd.alternatives.CopyFrom(ask_alternatives)
                scene.asks[t0] = _Ask(ticket, ask_plans, ask_alternatives)
                expect += 1
            else:
                scene.prune()
            updates.append(upd)
        ends = list(end_scenes)
        for sid in ends:
            self._scenes.setdefault(sid, _Scene()).ending = ticket
            self._rosters.pop(sid, None)  # ended after this tick's updates: a later frame starts a new scene
            expect += 1
        self._expect[ticket] = expect
        self._results[ticket] = {}
        msg = pb.SessionRequest(tick=pb.SessionTick(scenes=updates, end_scenes=ends))
        return ticket, self._counted(msg) if live else msg

    def stats_message(self) -> pb.SessionRequest:
        """A StatsRequest; its answer is kept for `take_stats`."""
        if self._closed:
            raise RuntimeError("the session is closed")
        self._stats_due += 1
        return self._counted(pb.SessionRequest(stats=pb.StatsRequest()))

    def _counted(self, msg: pb.SessionRequest) -> pb.SessionRequest:
        self.bytes_sent += msg.ByteSize()
        return msg

    def collecting(self, ticket: int) -> None:
        """`collect(ticket)` starts: answers no forecast asked go into that tick."""
        if ticket not in self._expect:
            raise KeyError(f"tick {ticket} was never sent or is already collected")
        self._collecting = ticket

    def collected(self, ticket: int) -> bool:
        return self._expect[ticket] == 0

    def take_results(self, ticket: int) -> dict[str, SceneAnswer]:
        self._collecting = None
        del self._expect[ticket]
        return self._results.pop(ticket)

    def has_stats(self) -> bool:
        return bool(self._stats)

    def take_stats(self) -> SessionStats:
        return self._stats.pop(0)

    # ------------------------------------------------------------------------------------------- answers

    def on_response(self, resp: pb.SessionResponse) -> None:
        """An answer of the current call (not `opened`): into its tick, the stats, or `late`."""
        which = resp.WhichOneof("kind")
        if which == "stats":
            if self._stats_due:
                self._stats_due -= 1
                self._stats.append(SessionStats.from_pb(resp.stats))
            return
        if which != "answer":
            return
        a = resp.answer
        sid, kind = a.scene_id, a.WhichOneof("answer")
        scene = self._scenes.get(sid)
        if kind == "ended":
            answer = SceneAnswer(sid, a.t, ended=a.ended)
            if scene is not None and scene.ending is not None:
                self._deliver(scene.ending, answer)
                del self._scenes[sid]
            else:  # gone idle on the server: nothing of it is held there any more
                self._rosters.pop(sid, None)
                if scene is not None:
                    scene.frames.clear()
                self._deliver_unasked(answer)
            return
        if kind == "error":
            err = PedcastError.from_status(a.error, scene_id=sid)
            answer = SceneAnswer(sid, a.t, error=err)
            roster = self._rosters.get(sid)
            if roster is not None and err.code == grpc.StatusCode.INVALID_ARGUMENT:
                roster.lost = True  # the update may have been refused (the frame rules, the bounds), its roster change with it
            if scene is not None and err.code == grpc.StatusCode.INVALID_ARGUMENT and any(
                    v.field.startswith(("frames", "compact")) for v in err.violations):
                # the update broke a rule and the server kept none of its frames: neither does this client
                sent = next((tk for f, tk in scene.frames if f.t == a.t), None)
                scene.frames = [(f, tk) for f, tk in scene.frames if tk != sent]
        elif kind == "warming_up":
            answer = SceneAnswer(sid, a.t, warming_up=WarmingUp(a.warming_up.history_s, a.warming_up.needed_s))
        else:
            answer = SceneAnswer(sid, a.t, forecast=cv.Forecast.from_pb(a.forecast))
        ask = scene.asks.pop(a.t, None) if scene is not None else None
        if ask is None:
            if kind == "error":
                self._deliver_unasked(answer)
            else:
                self.duplicates += 1
            return
        scene.prune()
        self._deliver(ask.ticket, answer)

    def _deliver(self, ticket: int, answer: SceneAnswer) -> None:
        results = self._results.get(ticket)
        if results is None:
            self.late.append(answer)
            return
        have = results.get(answer.scene_id)
        if have is None:
            results[answer.scene_id] = answer
        else:  # a forecast and the scene's end in one tick
            results[answer.scene_id] = replace(have, ended=have.ended or answer.ended, error=have.error or answer.error)
        self._expect[ticket] -= 1

    def _deliver_unasked(self, answer: SceneAnswer) -> None:
        """An answer no forecast asked: into the tick being collected, unless that tick has one for the scene."""
        results = self._results.get(self._collecting) if self._collecting is not None else None
        if results is not None and answer.scene_id not in results:
            results[answer.scene_id] = answer
        else:
            self.late.append(answer)
