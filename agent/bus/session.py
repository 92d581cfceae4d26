"""SwarmBus: the one Zenoh session of an agent or ground-station command, and what it does.

::

    with SwarmBus("tcp/127.0.0.1:7447", swarm="default") as bus:
        bus.on_states(lambda state, recv_s: ...)        # decoded UavState + receive time
        near = bus.on_states(callback, ids={2, 3})       # only these UAVs' states ...
        near.set_ids({3, 4})                             # ... as the neighbours change
        bus.serve_settings(store)                        # answer late joiners
        bus.declare_presence(uav_id)                     # liveliness token
        current = bus.fetch_settings()                   # newest of each kind in the swarm
        bus.publish(UavState(...))

Callbacks run on a Zenoh thread, or, when the bus is given an asyncio ``loop``, on that loop.
They receive the validated payload object and the receive time (``time.time()`` when the sample
arrived). Payloads that fail validation are counted in ``bus.counters`` and dropped; a callback
that raises is logged and counted, never fatal.

The hand-over to a loop is bounded: a loop that falls behind the bus (a flood, a loaded
machine) would otherwise queue every sample in between. States, stats and intruder tracks are
periodic and only the newest of a key matters, so a sample still waiting when a newer one
arrives on its key is replaced (counted as ``superseded``); settings and presence events are
kept in order. At most MAX_PENDING samples wait; more are dropped and counted (``overflowed``).

The session is closed by ``close()`` / leaving the ``with`` block, at interpreter exit, and,
inside a ``with`` block in the main thread, on SIGTERM (turned into ``SystemExit(143)`` so that
``with`` blocks unwind; SIGINT already raises KeyboardInterrupt). A process that keeps a
callback subscriber and exits without closing its session would hang forever, so buses still
open at interpreter exit are closed from threading's exit hook.
"""

from __future__ import annotations

import asyncio
import atexit
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from agent.bus import keys
from agent.bus.payloads import (
    SETTING_TYPES,
    IntruderTrack,
    Payload,
    PayloadError,
    Setting,
    UavState,
    UavStats,
    decode,
    encode,
    key_for,
)
from agent.bus.newest import NewestStates
from agent.bus.presence import PresenceCallback, PresenceWatcher
from agent.bus.regions import RegionCallback, RegionWatcher
from agent.bus.settings import SettingsStore, merge_newest
from agent.bus.zconfig import client_config
from agent.errors import AgentError

log = logging.getLogger(__name__)

#: How long ``fetch_settings`` keeps asking by default. A reply normally comes within a few ms.
FETCH_TIMEOUT_S = 2.0
#: The error reply of a member that holds no settings yet.
NO_SETTINGS = b"no settings held"
#: Samples that may wait for the asyncio loop: every state and stats key of a full swarm
#: (2 x 254) twice over. Each waiting sample holds a decoded payload (about 1 KB): a flood of
#: distinct keys (intruder names) could fill 4096 of them, about 4 MB, while the loop stalls.
MAX_PENDING = 1024

_SETTING_CLASSES = tuple(SETTING_TYPES.values())
# Strong references: a bus dropped without close() must still be closed at exit.
_open_buses: set[SwarmBus] = set()


def _close_all() -> None:
    for bus in list(_open_buses):
        bus.close()


# A session left open keeps a non-daemon thread that the interpreter joins at exit before
# running atexit handlers (measured: a plain atexit hook never runs, the process hangs).
# threading's own exit hooks run before that join (concurrent.futures relies on them).
_register = getattr(threading, "_register_atexit", atexit.register)
_register(_close_all)


class BusError(AgentError):
    """The bus could not be opened or used (router unreachable, session closed, ...)."""


@dataclass
class BusCounters:
    """What a bus received and refused since it opened (read them any time)."""

    received: int = 0
    bad_payloads: int = 0
    callback_errors: int = 0
    superseded: int = 0  # replaced by a newer sample on its key before the loop took it
    overflowed: int = 0  # dropped: MAX_PENDING samples were already waiting
    last_bad: str = ""


class SwarmBus:
    """One Zenoh session bound to one swarm name."""

    def __init__(
        self,
        zenoh_spec: str | zenoh.Config,
        swarm: str = keys.DEFAULT_SWARM,
        *,
        loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        self.swarm = keys.check_name(swarm, "swarm name")
        self._config = client_config(zenoh_spec) if isinstance(zenoh_spec, str) else zenoh_spec
        self._loop = loop
        self._session: zenoh.Session | None = None
        self._lock = threading.Lock()
        self.counters = BusCounters()
        # Samples waiting for the loop, in arrival order: (callback, args) by key; a sample
        # that must not be replaced gets a key of its own.
        self._pending: dict[object, tuple[Callable[..., None], tuple[Any, ...]]] = {}
        self._drain_scheduled = False
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._entities: list[Any] = []  # subscribers, queryables, tokens: kept referenced
        self._watchers: list[PresenceWatcher] = []
        self._tokens: dict[int, zenoh.LivelinessToken] = {}
        self._region_tokens: dict[int, tuple[tuple[int, int], zenoh.LivelinessToken]] = {}
        self._own_watcher: PresenceWatcher | None = None
        self._old_sigterm: Any = None

    # --- lifetime ----------------------------------------------------------------------

    def open(self) -> SwarmBus:
        if self._session is None:
            try:
                self._session = zenoh.open(self._config)
            except Exception as exc:  # ZError: "Unable to connect to any of [...]" etc.
                raise BusError(f"cannot open the Zenoh session: {exc}") from None
            _open_buses.add(self)
        return self

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        with self._lock:
            session, self._session = self._session, None
        if session is None:
            return
        _open_buses.discard(self)
        self._publishers.clear()
        self._entities.clear()
        self._watchers.clear()
        self._own_watcher = None
        self._tokens.clear()
        self._region_tokens.clear()
        session.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise BusError("the swarm bus is not open")
        return self._session

    @property
    def is_open(self) -> bool:
        return self._session is not None

    def __enter__(self) -> SwarmBus:
        self.open()
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) in (
            signal.SIG_DFL,
            None,
        ):
            self._old_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_exit)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._old_sigterm is not None:
            signal.signal(signal.SIGTERM, self._old_sigterm)
            self._old_sigterm = None
        self.close()

    def zid(self) -> str:
        return str(self.session.zid())

    def routers(self) -> list[str]:
        """Zenoh ids of the routers this session is connected to (empty: no router link)."""
        return [str(z) for z in self.session.info.routers_zid()]

    # --- publishing --------------------------------------------------------------------

    def publish(self, obj: Payload) -> None:
        """Put ``obj`` on its key (state, stats, setting or intruder track)."""
        key = key_for(self.swarm, obj)
        data = encode(obj)
        pub = self._publishers.get(key)
        if pub is None:
            # States, stats and tracks are periodic: under congestion the newest matters and
            # old ones may drop. They are batched: the synchronous step publishes every UAV's
            # state at the same instant, and express (a batch per sample) overflowed the
            # router's two-batch link queues, losing 49 of 836 slot states at an observer
            # (none batched; bench/README.md); batching waits at most 1 ms. A setting is sent
            # once, express, and must not be dropped: it blocks instead.
            setting = isinstance(obj, _SETTING_CLASSES)
            congestion = zenoh.CongestionControl.BLOCK if setting else zenoh.CongestionControl.DROP
            pub = self._publishers[key] = self.session.declare_publisher(
                key, express=setting, congestion_control=congestion
            )
        pub.put(data)

    def clear_intruder(self, name: str) -> None:
        """Withdraw intruder track ``name`` (a delete on its key)."""
        self.session.delete(
            keys.intruder_key(self.swarm, name), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )

    # --- subscriptions -----------------------------------------------------------------

    def _deliver(self, callback: Callable[..., None], *args: Any, slot: object = None) -> None:
        """Call ``callback(*args)`` (on the loop if there is one). A sample still waiting in
        the same ``slot`` (a subscription's key) is replaced by this one."""
        if self._loop is None:
            self._call(callback, *args)
            return
        with self._lock:
            if slot is None:
                slot = object()
            if slot in self._pending:
                self.counters.superseded += 1
            elif len(self._pending) >= MAX_PENDING:
                self.counters.overflowed += 1
                return
            self._pending[slot] = (callback, args)
            if self._drain_scheduled:
                return
            self._drain_scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop closed while the bus still runs: nobody to tell
            pass

    def _drain(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
            self._drain_scheduled = False
        for callback, args in pending.values():
            self._call(callback, *args)

    def _call(self, callback: Callable[..., None], *args: Any) -> None:
        try:
            callback(*args)
        except Exception:
            with self._lock:
                self.counters.callback_errors += 1
            log.exception("bus callback %r failed", callback)

    def count_bad(self, key: str, exc: Exception) -> None:
        """Count a payload refused by this bus's user (a query's, say) as a bad payload."""
        self._bad(key, exc)

    def count_received(self) -> None:
        """Count a valid payload decoded by this bus's user (agent.bus.newest)."""
        with self._lock:
            self.counters.received += 1

    def _bad(self, key: str, exc: Exception) -> None:
        with self._lock:
            self.counters.bad_payloads += 1
            self.counters.last_bad = f"{key}: {exc}"
        log.debug("dropped bad payload on %s: %s", key, exc)

    def _subscribe(
        self,
        key_expr: str,
        kind: type | tuple[type, ...],
        callback: Callable[[Any, float], None],
        on_delete: Callable[[str, float], None] | None = None,
        *,
        newest_only: bool = True,
        with_bytes: bool = False,
    ) -> zenoh.Subscriber:
        """``callback(obj, recv_s)``, or with ``with_bytes`` ``callback(key, obj, data, recv_s)``."""
        subscription = object()  # a put and a delete of one key share a slot: the newest wins

        def on_sample(sample: zenoh.Sample) -> None:
            recv_s = time.time()
            key = str(sample.key_expr)
            slot = (subscription, key) if newest_only else None
            if sample.kind == zenoh.SampleKind.DELETE:
                if on_delete is not None:
                    self._deliver(on_delete, key, recv_s, slot=slot)
                return
            data = sample.payload.to_bytes()
            try:
                obj = decode(key, data)
            except PayloadError as exc:
                self._bad(key, exc)
                return
            if not isinstance(obj, kind):  # cannot happen with our wildcards; belt and braces
                self._bad(key, PayloadError(f"unexpected {type(obj).__name__}"))
                return
            with self._lock:
                self.counters.received += 1
            if with_bytes:
                self._deliver(callback, key, obj, data, recv_s, slot=slot)
            else:
                self._deliver(callback, obj, recv_s, slot=slot)

        subscriber = self.session.declare_subscriber(key_expr, on_sample)
        self._entities.append(subscriber)
        return subscriber

    def _unsubscribe(self, subscriber: zenoh.Subscriber) -> None:
        """Undeclare a subscriber of ``_subscribe`` (nothing once the bus is closed)."""
        self.undeclare(subscriber)

    def undeclare(self, entity: Any) -> None:
        """Undeclare a subscriber or queryable this bus declared (nothing once it is closed):
        a co-hosted agent that leaves withdraws its own, the session stays open."""
        if entity in self._entities:
            self._entities.remove(entity)
            entity.undeclare()

    def on_states(
        self, callback: Callable[[UavState, float], None], ids: Iterable[int] | None = None
    ) -> StateSubscription:
        """UavStates of the swarm (including this process's own, if it publishes).

        ``ids`` None: every UAV's (a ground station). ``ids`` given: only those UAVs' (an
        agent's neighbours), one subscriber per UAV key, so that the router forwards this
        session only those and the deliveries per step grow with the neighbours, not with
        the swarm. The returned subscription changes the set (``set_ids``) as the
        neighbours change.
        """
        subscription = StateSubscription(self, callback)
        if ids is None:
            subscription.subscribe_all()
        else:
            subscription.set_ids(ids)
        return subscription

    def newest_states(self) -> NewestStates:
        """Every UAV's newest state, decoded when read (agent.bus.newest): for a reader that
        looks now and then, not one that needs each state as it comes."""
        newest = NewestStates(self)
        self._entities.append(newest.subscriber)
        return newest

    def on_stats(self, callback: Callable[[UavStats, float], None]) -> None:
        self._subscribe(keys.all_stats(self.swarm), UavStats, callback)

    def on_settings(self, callback: Callable[[Setting, float], None]) -> None:
        """Every setting put on ``swarm/<s>/cmd/<kind>`` from now on (any kind)."""
        # Each one, in order: two settings of a kind may come from two senders, newest revision wins.
        self._subscribe(keys.all_cmds(self.swarm), _SETTING_CLASSES, callback, newest_only=False)

    def on_intruders(
        self,
        callback: Callable[[IntruderTrack, float], None],
        on_clear: Callable[[str, float], None] | None = None,
    ) -> None:
        """Intruder tracks; ``on_clear(name, recv_s)`` when a track is withdrawn."""
        self._subscribe(keys.all_intruders(self.swarm), IntruderTrack, callback,
                        self._intruder_cleared(on_clear, by_key=False))

    def _intruder_cleared(self, on_clear: Callable[[str, float], None] | None,
                          by_key: bool) -> Callable[[str, float], None]:
        """The delete handler of an intruder subscriber: ``on_clear(name or key, recv_s)``
        for a delete on a track's key; a key that names no track is a bad payload."""

        def cleared(key: str, recv_s: float) -> None:
            try:
                name = keys.parse_key(key).name
            except keys.BusKeyError as exc:
                self._bad(key, exc)
                return
            if on_clear is not None and name is not None:
                on_clear(key if by_key else name, recv_s)
        return cleared

    def on_published(
        self,
        callback: Callable[[str, Payload, bytes, float], None],
        on_clear: Callable[[str, float], None] | None = None,
    ) -> None:
        """``callback(key, payload, data, recv_s)`` for every valid payload put on the swarm's
        state, stats, setting and intruder keys, each one (none replaced by a newer one while
        a loop is behind), with its key and its own bytes: a recorder writes those as they
        came, already checked, instead of encoding the payload again. ``on_clear(key,
        recv_s)`` when an intruder track is withdrawn."""
        for key_expr, kind in ((keys.all_states(self.swarm), UavState), (keys.all_stats(self.swarm), UavStats),
                               (keys.all_cmds(self.swarm), _SETTING_CLASSES),
                               (keys.all_intruders(self.swarm), IntruderTrack)):
            on_delete = self._intruder_cleared(on_clear, by_key=True) if kind is IntruderTrack else None
            self._subscribe(key_expr, kind, callback, on_delete, newest_only=False, with_bytes=True)

    # --- presence ----------------------------------------------------------------------

    def declare_presence(self, uav_id: int) -> None:
        """Hold the liveliness token of UAV ``uav_id`` until the bus closes.

        Declare the settings queryable (``serve_settings``) first: a joiner that sees the
        token then finds the queryable too.
        """
        key = keys.presence_key(self.swarm, uav_id)
        if uav_id not in self._tokens:
            self._tokens[uav_id] = self.session.liveliness().declare_token(key)

    def withdraw_presence(self, uav_id: int) -> None:
        """Drop UAV ``uav_id``'s liveliness token: the swarm sees it leave, as if its process
        had ended, while the session serves the other UAVs it holds tokens for."""
        for token in (self._tokens.pop(uav_id, None), self._region_tokens.pop(uav_id, (None, None))[1]):
            if token is not None:
                token.undeclare()

    def place(self, uav_id: int, pos_ned_m) -> bool:
        """Hold UAV ``uav_id``'s region token for the cell of ``pos_ned_m`` (swarm frame);
        True when that moved it. The new token is declared before the old one goes, so a
        watcher never sees the UAV in no cell."""
        try:
            cell = keys.cell_of(pos_ned_m)
        except keys.BusKeyError:  # thousands of km out: keep the last cell rather than fail
            return False
        old = self._region_tokens.get(uav_id)
        if old is not None and old[0] == cell:
            return False
        token = self.session.liveliness().declare_token(keys.region_key(self.swarm, cell, uav_id))
        self._region_tokens[uav_id] = (cell, token)
        if old is not None:
            old[1].undeclare()
        return True

    def region(self, uav_id: int) -> tuple[int, int] | None:
        """The cell this bus holds UAV ``uav_id``'s region token for, if any."""
        held = self._region_tokens.get(uav_id)
        return None if held is None else held[0]

    def watch_regions(self, on_change: RegionCallback) -> RegionWatcher:
        """Every UAV's region token as it appears and goes (existing ones at once)."""
        watcher = RegionWatcher(self.session, self.swarm, self._deliver, on_change)
        self._entities.append(watcher)
        return watcher

    def watch_presence(
        self, on_join: PresenceCallback | None = None, on_leave: PresenceCallback | None = None
    ) -> PresenceWatcher:
        """Members of the swarm with join/leave callbacks (existing members join at once)."""
        watcher = PresenceWatcher(self.session, self.swarm, self._deliver, on_join, on_leave)
        self._watchers.append(watcher)
        return watcher

    def present_ids(self, timeout_s: float = 1.0) -> frozenset[int]:
        """The UAV ids whose tokens are alive now.

        Measured with zenoh 1.10.2 clients: a liveliness ``get`` in a session that also has a
        liveliness subscriber can answer from that subscriber's incomplete local view and
        miss tokens that exist. So this takes the union of a ``get`` and the bus's own
        watcher, read after the get has finished. The watcher is declared after the first
        get, not before it: declared just before, it made the get answer from its still
        empty view (no UAV present, in a CI run with six of them up).
        """
        ids = set()
        for reply in self.session.liveliness().get(keys.all_presence(self.swarm), timeout=timeout_s):
            sample = reply.ok
            if sample is None:
                continue
            try:
                parsed = keys.parse_key(str(sample.key_expr))
            except keys.BusKeyError:
                continue
            if parsed.topic == "presence" and parsed.uav_id is not None:
                ids.add(parsed.uav_id)
        if self._own_watcher is None:
            self._own_watcher = self.watch_presence()
        return frozenset(ids | self._own_watcher.members())

    def serve_queries(self, key_expr: str, on_query: Callable[[zenoh.Query], None]) -> zenoh.Queryable:
        """Answer queries on ``key_expr`` until the bus closes (or ``undeclare`` of the
        queryable returned). ``on_query`` runs on a Zenoh thread; the asker's query ends once
        the Query object is dropped (``query.drop()``)."""
        queryable = self.session.declare_queryable(key_expr, on_query)
        self._entities.append(queryable)
        return queryable

    # --- settings distribution ----------------------------------------------------------

    def serve_settings(self, store: SettingsStore) -> zenoh.Queryable:
        """Answer queries on ``swarm/<s>/cmd/**`` with what ``store`` holds (one queryable
        per call: each co-hosted agent declares its own, so that a joiner counts it as one
        member answering, as it would count a process of its own)."""

        def on_query(query: zenoh.Query) -> None:
            with query:  # the query finishes for the asker only once every Query is dropped
                asked = query.key_expr
                replied = False
                for kind, setting in store.snapshot().items():
                    key = keys.cmd_key(self.swarm, kind)
                    if asked.intersects(key):
                        query.reply(key, encode(setting))
                        replied = True
                if not replied:
                    # An error reply tells the asker this member answered and holds nothing,
                    # so it does not wait for it.
                    query.reply_err(NO_SETTINGS)

        return self.serve_queries(keys.all_cmds(self.swarm), on_query)

    def fetch_settings(
        self, *, timeout_s: float = FETCH_TIMEOUT_S, own_ids: Iterable[int] = ()
    ) -> dict[str, Setting]:
        """The newest setting of each kind that the other members of the swarm run.

        Asks every queryable on ``swarm/<s>/cmd/**`` except this session's own. Right after
        a remote declaration a query can reach nobody, so while fewer queryables have answered
        than there are other members present (liveliness tokens, ``own_ids`` excluded: the
        UAVs this session holds tokens for), it asks again when Zenoh reports a change in
        matching queryables (or after a short while), until ``timeout_s``. A responder is a
        queryable (session id and entity id), so K co-hosted agents in one session, each
        serving its own, count as K members. With no other member present it returns after
        one round.
        """
        deadline = time.monotonic() + timeout_s
        changed = threading.Event()
        querier = self.session.declare_querier(
            keys.all_cmds(self.swarm),
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE),
            allowed_destination=zenoh.Locality.REMOTE,
            timeout=max(0.05, timeout_s),
        )
        try:
            matching = querier.declare_matching_listener(lambda _status: changed.set())
            try:
                found: list[Setting] = []
                responders: set[tuple[str, int]] = set()
                while True:
                    changed.clear()
                    self._fetch_round(querier, found, responders)
                    others = self.present_ids(timeout_s=max(0.05, deadline - time.monotonic()))
                    others -= set(own_ids)
                    remaining = deadline - time.monotonic()
                    if len(responders) >= len(others) or remaining <= 0:
                        return merge_newest(found)
                    # The cap covers a queryable that appears without a matching-status
                    # change (another one already matched).
                    changed.wait(min(remaining, 0.1))
            finally:
                matching.undeclare()
        finally:
            querier.undeclare()

    def _fetch_round(self, querier: zenoh.Querier, found: list[Setting],
                     responders: set[tuple[str, int]]) -> None:
        for reply in querier.get():  # iterates until every queryable finished or the timeout
            if reply.replier_id is not None:  # it answered, maybe with nothing or garbage
                responders.add((str(reply.replier_id.zid), reply.replier_id.eid))
            sample = reply.ok
            if sample is None:
                continue
            key = str(sample.key_expr)
            try:
                setting = decode(key, sample.payload)
            except PayloadError as exc:
                self._bad(key, exc)
                continue
            found.append(setting)  # type: ignore[arg-type]


class StateSubscription:
    """The UavStates one callback receives: every UAV's, or those of a set of ids.

    ``set_ids`` subscribes to the ids added and undeclares those removed, so a state of a
    UAV kept in the set is never missed across a change. Switching between every UAV's and
    a set, the new subscribers are declared before the old ones go: a state may then arrive
    twice (same id and seq), never not at all. Safe to call from any thread, a Zenoh
    callback's included.
    """

    def __init__(self, bus: SwarmBus, callback: Callable[[UavState, float], None]) -> None:
        self._bus = bus
        self._callback = callback
        self._lock = threading.Lock()
        self._by_id: dict[int, zenoh.Subscriber] = {}
        self._all: zenoh.Subscriber | None = None

    @property
    def ids(self) -> frozenset[int] | None:
        """The UAV ids subscribed to; None: every UAV."""
        with self._lock:
            return None if self._all is not None else frozenset(self._by_id)

    def subscribe_all(self) -> None:
        """Every UAV's states (one wildcard subscriber) instead of a set of ids."""
        with self._lock:
            if self._all is None:
                self._all = self._bus._subscribe(keys.all_states(self._bus.swarm), UavState,
                                                 self._callback)
            for subscriber in self._by_id.values():
                self._bus._unsubscribe(subscriber)
            self._by_id.clear()

    def set_ids(self, ids: Iterable[int]) -> None:
        """Only these UAVs' states from now on (BusKeyError for an id out of 1..254)."""
        wanted = {keys.check_uav_id(i) for i in ids}
        with self._lock:
            for uav_id in sorted(wanted - self._by_id.keys()):
                self._by_id[uav_id] = self._bus._subscribe(
                    keys.state_key(self._bus.swarm, uav_id), UavState, self._callback)
            for uav_id in sorted(self._by_id.keys() - wanted):
                self._bus._unsubscribe(self._by_id.pop(uav_id))
            if self._all is not None:
                self._bus._unsubscribe(self._all)
                self._all = None

    def close(self) -> None:
        """Receive nothing more."""
        with self._lock:
            for subscriber in [*self._by_id.values(), *filter(None, [self._all])]:
                self._bus._unsubscribe(subscriber)
            self._by_id.clear()
            self._all = None


def _sigterm_to_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)
