"""AgentHost: the agents of one process, on one asyncio loop and one Zenoh session.

``swarm-agent --ids 1-50`` hosts fifty UAVs' agents in one process; ``--id I`` (and
``Agent(options).run()``) is a host of one, on the same code path. What is shared and what
stays each UAV's own:

- one :class:`~agent.bus.session.SwarmBus` session. One subscription each for settings and
  intruder tracks, and one for the states of the UAVs its agents need (agent.interest: their
  topology neighbours and those within reach, by per-UAV keys, kept current as the UAVs move
  and the settings change; every UAV's with ``all_states``): a sample is decoded and
  validated once, then handed to every hosted agent (each takes what concerns it: a state
  into its neighbour table, a setting checked against its own id). One settings fetch on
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
see a process end) and stops feeding it, and the others fly on. A vehicle that cannot be
reached only keeps its own agent retrying. ``run()`` returns 0 when every agent stopped on
stop(), 1 when any failed; it returns by itself once all have failed.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Sequence

from agent.app import Agent
from agent.bus.payloads import IntruderTrack, Setting, UavState
from agent.bus.session import StateSubscription, SwarmBus
from agent.errors import AgentError
from agent.interest import Cell, wanted_ids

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
            agent.withdraw()
            self._changed()
            self.failed[agent.uav_id] = exc
            flying = len(self.agents) - len(self.failed)
            log.error("UAV %d left the swarm (%s); %d co-hosted agent%s fly on", agent.uav_id, exc,
                      flying, "" if flying == 1 else "s")

    # One subscription of each kind for all hosted agents: decoded once, handed to each.

    def _feed(self, take, *args) -> None:
        for agent in self._fed:
            try:
                take(agent, *args)
            except Exception:  # one agent's bug must not keep the sample from the others
                log.exception("UAV %d could not take a bus sample", agent.uav_id)

    def _on_state(self, state: UavState, recv_s: float) -> None:
        if self._interest is None or self._interest.wants(state.id):
            self._feed(Agent.on_state, state, recv_s)

    def _on_setting(self, setting: Setting, recv_s: float) -> None:
        self._feed(Agent.on_setting, setting, recv_s)
        self._changed()

    def _changed(self) -> None:
        if self._interest is not None:
            self._interest.changed()

    def _on_intruder(self, track: IntruderTrack, recv_s: float) -> None:
        self._feed(Agent.on_intruder, track, recv_s)

    def _on_intruder_clear(self, name: str, recv_s: float) -> None:
        self._feed(Agent.on_intruder_clear, name, recv_s)


class _Interest:
    """The host's state subscription kept to what its agents need (agent.interest).

    Recomputed, at most once a loop turn, when what it depends on changes: a hosted UAV
    crosses a cell, another UAV's region token moves or goes, a UAV joins or leaves, a
    setting is applied, a hosted agent fails. A UAV dropped from the set while its token
    lives (it flew out of reach) is forgotten by every hosted agent's table: its states stop
    coming, and it must not stay on as a silent UAV where it was last heard. One whose token
    went (its agent died) is kept: its vehicle holds there.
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
        self._wanted: frozenset[int] | None = None  # None: every UAV's (until started)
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

    def wants(self, uav_id: int) -> bool:
        """Whether a state of ``uav_id`` goes to the agents: one that comes in after its
        subscription went (in flight, or during a switch) must not put back what was forgotten."""
        return self._wanted is None or uav_id in self._wanted

    def changed(self) -> None:
        if self._started and not self._scheduled:
            self._scheduled = True
            asyncio.get_running_loop().call_soon(self._update)

    def _update(self) -> None:
        self._scheduled = False
        fed = self._host._fed
        cells = dict(self._cells)
        for agent in fed:
            own = self._bus.region(agent.uav_id)
            if own is not None:
                cells[agent.uav_id] = own
        wanted = wanted_ids([agent.interest() for agent in fed], cells, self._present)
        before = self._states.ids
        if before == wanted:
            return
        self._wanted = wanted
        self._states.set_ids(wanted)
        if before is not None:
            log.info("UAV(s) %s take the states of %d UAVs (+%s, -%s)", ",".join(str(a.uav_id) for a in fed),
                     len(wanted), sorted(wanted - before), sorted(before - wanted))
        known = set().union(*(agent.table.known_ids() for agent in fed)) if before is None else before
        gone = sorted(j for j in known - wanted if j in self._live)
        for uav_id in gone:
            for agent in fed:
                agent.table.forget(uav_id)
        if gone:
            log.info("out of reach of UAV(s) %s: states of %s no longer taken",
                     ",".join(str(a.uav_id) for a in fed), gone)
