"""AgentHost: the agents of one process, on one asyncio loop and one Zenoh session.

``swarm-agent --ids 1-50`` hosts fifty UAVs' agents in one process; ``--id I`` (and
``Agent(options).run()``) is a host of one, on the same code path. What is shared and what
stays each UAV's own:

- one :class:`~agent.bus.session.SwarmBus` session. One subscription each for settings and
  intruder tracks, and one for the states of the UAVs its agents need (agent.interest: the
  union over the hosted agents of their topology neighbours and those within reach, by
  per-UAV keys, kept current as the UAVs move and the settings change; every UAV's with
  ``all_states``). A sample is decoded and validated once. A setting or a track is then
  handed to every hosted agent (each takes what concerns it: a setting checked against its
  own id); a state only to the agents whose own interest wants it (every agent with
  ``all_states``), so that each agent's neighbour table, and each control step's walk of it,
  holds what that agent needs and not what its co-hosted ones do. One settings fetch on
  joining, for all of them, leaving out their own ids.
- each UAV's bus identity is its own, as a process of its own would have it: its presence
  token, its state and stats keys, its settings queryable (what it runs; a joiner counts
  answering queryables against present UAVs, so one shared queryable would make every
  joiner wait out its timeout), its mission queryable. A ground station cannot tell
  co-hosted agents from separate processes. The bus counters in each UAV's stats
  (``bad_payloads``, ``bus_shed``) are the shared session's.
- each agent's logic, vehicle link, control loop and timing are its own tasks on the shared
  loop.

Failure containment: an agent whose task raises (:class:`~agent.app.AgentFailed`) has put its
vehicle on hold (if it flew formation; in any other mode the autopilot holds by itself). The
host then withdraws its presence token and queryables (the swarm sees it leave, as it would
see a process end) and stops feeding it (no sample of any kind from then on), and the others
fly on. A vehicle that cannot be reached only keeps its own agent retrying. ``run()`` returns
0 when every agent stopped on stop(), 1 when any failed; it returns by itself once all have
failed.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Container, Sequence

from agent.app import Agent
from agent.bus.payloads import IntruderTrack, Setting, UavState
from agent.bus.session import StateSubscription, SwarmBus
from agent.errors import AgentError
from agent.interest import Cell, wanted_by

log = logging.getLogger(__name__)


class AgentHost:
    """Runs ``agents`` (distinct UAV ids, one Zenoh config and swarm) on one session."""

    def __init__(self, agents: Sequence[Agent]) -> None:
        if not agents:
            raise AgentError("an agent host needs at least one agent")
        ids = [a.uav_id for a in agents]
        if len(set(ids)) != len(ids):
            raise AgentError(f"UAV ids hosted twice: {sorted(i for i in set(ids) if ids.count(i) > 1)}")
        first = agents[0].options
        if any((a.options.zenoh, a.options.swarm) != (first.zenoh, first.swarm) for a in agents):
            raise AgentError("co-hosted agents share one Zenoh session: give them one --zenoh and --swarm")
        self.agents = list(agents)
        self.failed: dict[int, Exception] = {}
        self._fed: list[Agent] = []  # the agents the bus samples go to (failed ones leave)
        self._interest: _Interest | None = None

    def stop(self) -> None:
        for agent in self.agents:
            agent.stop()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        first = self.agents[0].options
        bus = SwarmBus(first.zenoh, first.swarm, loop=loop)
        bus.open()
        try:
            for agent in self.agents:
                agent.attach(bus, loop)
            self._fed = list(self.agents)
            bus.on_settings(self._on_setting)
            states = bus.on_states(self._on_state)
            if not first.all_states:
                self._interest = _Interest(self, bus, states)
            bus.on_intruders(self._on_intruder, self._on_intruder_clear)
            for agent in self.agents:
                bus.declare_presence(agent.uav_id)
            ids = [agent.uav_id for agent in self.agents]
            current = await loop.run_in_executor(None, lambda: bus.fetch_settings(own_ids=ids))
            for agent in self.agents:
                agent.take_settings(current)
            if self._interest is not None:  # every state until the agents know their settings
                self._interest.start()
            await asyncio.gather(*(self._fly(agent) for agent in self.agents))
        finally:
            bus.close()
        return 1 if self.failed else 0

    async def _fly(self, agent: Agent) -> None:
        try:
            await agent.fly()
        except Exception as exc:  # AgentFailed, or its clean-up failing too: this UAV's alone
            self._fed.remove(agent)
            if self._interest is not None:
                self._interest.drop(agent)
            agent.withdraw()
            self.failed[agent.uav_id] = exc
            flying = len(self.agents) - len(self.failed)
            log.error("UAV %d left the swarm (%s); %d co-hosted agent%s fly on", agent.uav_id, exc,
                      flying, "" if flying == 1 else "s")

    # One subscription of each kind for all hosted agents: decoded once, handed to each.

    def _feed(self, agents: Sequence[Agent], take, *args) -> None:
        for agent in agents:
            try:
                take(agent, *args)
            except Exception:  # one agent's bug must not keep the sample from the others
                log.exception("UAV %d could not take a bus sample", agent.uav_id)

    def _on_state(self, state: UavState, recv_s: float) -> None:
        takers = self._fed if self._interest is None else self._interest.takers(state.id)
        self._feed(takers, Agent.on_state, state, recv_s)

    def _on_setting(self, setting: Setting, recv_s: float) -> None:
        self._feed(self._fed, Agent.on_setting, setting, recv_s)
        self._changed()

    def _changed(self) -> None:
        if self._interest is not None:
            self._interest.changed()

    def _on_intruder(self, track: IntruderTrack, recv_s: float) -> None:
        self._feed(self._fed, Agent.on_intruder, track, recv_s)

    def _on_intruder_clear(self, name: str, recv_s: float) -> None:
        self._feed(self._fed, Agent.on_intruder_clear, name, recv_s)


class _Interest:
    """The host's state subscription kept to what its agents need, and each state routed to
    the agents that need it (agent.interest).

    Recomputed, at most once a loop turn, when what it depends on changes: a hosted UAV
    crosses a cell, another UAV's region token moves or goes, a UAV joins or leaves, a
    setting is applied, a hosted agent fails. Each hosted agent has its own set
    (:func:`~agent.interest.wanted_by`); the subscription is their union, and a state goes to
    the agents whose set holds its UAV (:meth:`takers`, one look-up per state). A UAV that
    drops out of an agent's set while its token lives (it flew out of that agent's reach) is
    forgotten by that agent's table: its states stop coming to it, and it must not stay on as
    a silent UAV where it was last heard. One whose token went (its agent died) is kept: its
    vehicle holds there; an agent that comes to want it later is handed its last state from a
    co-hosted agent's table.
    """

    def __init__(self, host: AgentHost, bus: SwarmBus, states: StateSubscription) -> None:
        self._host = host
        self._bus = bus
        self._states = states
        self._cells: dict[int, Cell] = {}  # the newest cell of each UAV, kept after its token goes
        self._live: dict[int, Cell] = {}  # the cell of each live token
        self._present: set[int] = set()
        self._scheduled = False
        self._started = False
        self._wanted: dict[int, frozenset[int]] = {}  # each fed agent's set, by its UAV id
        # uav id -> the agents its states go to; None: every fed agent takes every state (until started)
        self._routes: dict[int, tuple[Agent, ...]] | None = None
        for agent in host.agents:
            agent.on_moved = self.changed
        bus.watch_presence(self._joined, self._left)
        bus.watch_regions(self._region)

    def start(self) -> None:
        self._started = True
        self.changed()

    def _joined(self, uav_id: int) -> None:
        self._present.add(uav_id)
        self.changed()

    def _left(self, uav_id: int) -> None:
        self._present.discard(uav_id)
        self.changed()

    def _region(self, uav_id: int, cell: Cell, appeared: bool) -> None:
        if appeared:
            self._cells[uav_id] = self._live[uav_id] = cell
        elif self._live.get(uav_id) == cell:  # not the old cell of a move (new one came first)
            del self._live[uav_id]
        self.changed()

    def takers(self, uav_id: int) -> Sequence[Agent]:
        """The agents a state of ``uav_id`` goes to: those that want it now. One that comes in
        after an agent stopped wanting it (in flight, or during a switch) must not put back
        what that agent forgot; before the start, every fed agent."""
        if self._routes is None:
            return self._host._fed
        return self._routes.get(uav_id, ())

    def drop(self, agent: Agent) -> None:
        """``agent`` failed: no state goes to it from now, not only from the recompute on."""
        if self._routes is not None:
            self._routes = {j: tuple(a for a in to if a is not agent) for j, to in self._routes.items()}
        self.changed()

    def changed(self) -> None:
        if self._started and not self._scheduled:
            self._scheduled = True
            asyncio.get_running_loop().call_soon(self._update)

    def _update(self) -> None:
        self._scheduled = False
        fed = list(self._host._fed)
        cells = dict(self._cells)
        for agent in fed:
            own = self._bus.region(agent.uav_id)
            if own is not None:
                cells[agent.uav_id] = own
        wanted = wanted_by([agent.interest() for agent in fed], cells, self._present)
        # by the tables, not by the sets' changes: they hold what each agent took, every
        # UAV's before the start, and one kept when its token went that came back out of reach
        gone = _forgotten(fed, wanted, self._live)
        _hand_on_the_last(fed, wanted, self._live)
        if self._routes is None or wanted != self._wanted:
            self._wanted = wanted
            self._routes = _routes(fed, wanted)
            union = frozenset().union(*wanted.values())
            before = self._states.ids
            if union != before:
                self._states.set_ids(union)
                if before is not None:
                    log.info("UAV(s) %s take the states of %d UAVs (+%s, -%s)", _ids(fed), len(union),
                             sorted(union - before), sorted(before - union))
        if gone:  # at INFO only those no hosted agent takes: one agent's edges come and go often
            log.debug("forgotten out of reach: %s",
                      "; ".join(f"UAV {j} by {_ids(by)}" for j, by in sorted(gone.items())))
            dropped = sorted(j for j in gone if j not in self._states.ids)
            if dropped:
                log.info("out of reach of UAV(s) %s: states of %s no longer taken", _ids(fed), dropped)


def _forgotten(fed: Sequence[Agent], wanted: dict[int, frozenset[int]],
               live: Container[int]) -> dict[int, list[Agent]]:
    """Have each agent's table forget the UAVs it knows, no longer wants and whose tokens live
    (a UAV whose token went is kept where it was last heard); the agents that forgot each."""
    gone: dict[int, list[Agent]] = {}
    for agent in fed:
        own = wanted[agent.uav_id]
        for j in agent.table.known_ids():
            if j not in own and j in live:
                agent.table.forget(j)
                gone.setdefault(j, []).append(agent)
    return gone


def _hand_on_the_last(fed: Sequence[Agent], wanted: dict[int, frozenset[int]], live: Container[int]) -> None:
    """Give each agent that wants a UAV with no live token and knows nothing of it the newest
    state of it a co-hosted agent's table holds: if its token went (its agent died), no more
    states of it will come, and its vehicle holds where it was last heard (as when every
    co-hosted agent took every state); if it never held one, that state was coming anyway."""
    for agent in fed:
        for j in wanted[agent.uav_id]:
            if j in live or agent.table.newest(j) is not None:
                continue
            last = [s for s in (other.table.newest(j) for other in fed) if s is not None]
            if last:
                agent.table.offer(j, max(last, key=lambda s: s.stamp_s))


def _routes(fed: Sequence[Agent], wanted: dict[int, frozenset[int]]) -> dict[int, tuple[Agent, ...]]:
    """uav id -> the agents that want its states, in hosting order."""
    by_id: dict[int, list[Agent]] = {}
    for agent in fed:
        for j in wanted[agent.uav_id]:
            by_id.setdefault(j, []).append(agent)
    return {j: tuple(to) for j, to in by_id.items()}


def _ids(agents: Sequence[Agent]) -> str:
    return ",".join(str(a.uav_id) for a in agents)
