"""Vehicle against scripted autopilots on real sockets: what simvehicle does not do.

Older firmware (UDP) and ArduPilot SITL's TCP port, each a small script of MAVLink answers.

The scripted autopilot refuses SET_MESSAGE_INTERVAL and DO_SET_MODE as UNSUPPORTED (as
ArduPilot before 4.0 did) and only streams after REQUEST_DATA_STREAM; it changes mode on the
legacy SET_MODE message. It can fall silent and "reboot" to test lost-link recovery.
"""

from __future__ import annotations

import asyncio

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle import Vehicle
from tests.vehicle.mavpeer import Frames, UdpPeer

SYSID = 4
LOITER = 5


class OldArduCopter(UdpPeer):
    def __init__(self, key: bytes | None = None) -> None:
        super().__init__(key)
        self.frames = Frames(sysid=SYSID)
        self.custom_mode = 0
        self.streaming = False
        self.silent = False
        self.client = None
        self.armed = False
        self.heartbeats = True
        self.boot_ms = 0
        self.seen: dict[str, int] = {}
        self._task = None

    def datagram_received(self, data, addr) -> None:
        self.client = addr
        for msg in self.parser.parse_buffer(data) or []:
            kind = msg.get_type()
            self.seen[kind] = self.seen.get(kind, 0) + 1
            if self.silent:
                continue
            if kind == "COMMAND_LONG":
                ack = self.frames.mav.command_ack_encode(msg.command, 3, 0, 0, msg.get_srcSystem(),
                                                         msg.get_srcComponent())  # UNSUPPORTED
                self._send(ack)
            elif kind == "REQUEST_DATA_STREAM" and msg.req_stream_id == 6 and msg.start_stop:
                self.streaming = True
            elif kind == "SET_MODE" and msg.target_system == SYSID:
                self.custom_mode = msg.custom_mode

    def _send(self, msg) -> None:
        if self.client is not None:
            self.transport.sendto(self.frames.pack(msg), self.client)

    async def run(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            self.boot_ms += 50
            if self.silent:
                continue
            mav = self.frames.mav
            if self.heartbeats:
                base_mode = 1 | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self._send(mav.heartbeat_encode(2, 3, base_mode, self.custom_mode, 4))
            if self.streaming:
                self._send(mav.global_position_int_encode(self.boot_ms, -353632610, 1491652300, 584000, 0,
                                                          0, 0, 0, 0))

    def reboot(self, *, streaming: bool = False) -> None:
        self.custom_mode = 0
        self.armed = False
        self.boot_ms = 0
        self.streaming = streaming  # a rebooted ArduPilot before 4.0 streams nothing until asked again


def test_stream_and_mode_fallbacks_and_recovery_after_a_silent_reboot():
    async def run():
        fc = await OldArduCopter.open()
        task = asyncio.create_task(fc.run())
        vehicle = await Vehicle.connect(f"udpout://127.0.0.1:{fc.port}", timeout_s=10)
        try:
            assert vehicle.autopilot.name == "ardupilot"
            await vehicle.wait_for(lambda s: s.has_position, 5, "position via REQUEST_DATA_STREAM")
            assert fc.seen["REQUEST_DATA_STREAM"] >= 1 and fc.seen["COMMAND_LONG"] >= 1

            await vehicle.set_mode("LOITER")  # DO_SET_MODE unsupported -> SET_MODE
            assert vehicle.state.mode == "LOITER" and fc.custom_mode == LOITER

            fc.silent = True
            await vehicle.wait_for(lambda s: not s.link_alive, 10, "link lost")
            assert vehicle.state.heartbeat_age_s >= 1.0
            requests_before = fc.seen["REQUEST_DATA_STREAM"]
            fc.reboot()
            fc.silent = False
            state = await vehicle.wait_for(lambda s: s.link_alive and s.mode == "LOITER", 10,
                                           "link back and LOITER restored")
            assert fc.seen["REQUEST_DATA_STREAM"] > requests_before  # streams asked for again
            assert fc.streaming and state.has_position
        finally:
            await vehicle.close()
            task.cancel()
            fc.close()

    asyncio.run(run())


def test_a_vehicle_that_rebooted_is_disarmed_before_its_first_heartbeat():
    """Its position stream can come back before its HEARTBEAT; the armed flag of the flight
    before the reboot must not stay on the UAV now standing on the ground."""
    async def run():
        fc = await OldArduCopter.open()
        fc.armed = True
        fc.boot_ms = 600_000  # ten minutes into a flight
        task = asyncio.create_task(fc.run())
        vehicle = await Vehicle.connect(f"udpout://127.0.0.1:{fc.port}", timeout_s=10)
        try:
            await vehicle.wait_for(lambda s: s.has_position and s.armed, 5, "armed, with a position")
            fc.silent = True
            await vehicle.wait_for(lambda s: not s.link_alive, 10, "link lost")
            fc.reboot(streaming=True)
            fc.heartbeats = False
            fc.silent = False
            stamp = vehicle.state.position_stamp_s
            state = await vehicle.wait_for(lambda s: s.position_stamp_s > stamp, 5, "a position after the reboot")
            assert not state.link_alive  # no HEARTBEAT yet
            assert not state.armed
        finally:
            await vehicle.close()
            task.cancel()
            fc.close()

    asyncio.run(run())


def test_heartbeats_of_other_kinds_of_system_are_not_taken_for_the_autopilot():
    """A ground station's heartbeat (MAV_AUTOPILOT_INVALID) is ignored; a flight controller
    of a family without quirks here is refused with a clear error."""
    import pytest

    from agent.vehicle import ConnectTimeout, UnsupportedAutopilot

    async def run():
        peer = await UdpPeer.open()

        async def answer(autopilot: int) -> None:
            frames = Frames(sysid=9)
            while True:
                if peer.addrs:
                    peer.transport.sendto(frames.heartbeat(autopilot=autopilot), peer.addrs[-1])
                await asyncio.sleep(0.05)

        task = asyncio.create_task(answer(8))  # a GCS
        try:
            with pytest.raises(ConnectTimeout, match="none a HEARTBEAT from a matching autopilot"):
                await Vehicle.connect(f"udpout://127.0.0.1:{peer.port}", timeout_s=1.0)
            task.cancel()
            task = asyncio.create_task(answer(0))  # MAV_AUTOPILOT_GENERIC
            with pytest.raises(UnsupportedAutopilot, match="MAV_AUTOPILOT 0"):
                await Vehicle.connect(f"udpout://127.0.0.1:{peer.port}", timeout_s=5.0)
        finally:
            task.cancel()
            peer.close()

    asyncio.run(run())


class TcpArduCopter:
    """ArduPilot SITL's TCP port, scripted: heartbeats and positions to whoever connects,
    every command acknowledged."""

    def __init__(self) -> None:
        self.frames = Frames(sysid=SYSID)
        self.server = None
        self.connections = 0
        self._writers: set = set()

    async def start(self, port: int = 0) -> int:
        self.server = await asyncio.start_server(self._serve, "127.0.0.1", port)
        return self.server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        self.server.close()
        for writer in list(self._writers):
            writer.close()
        await self.server.wait_closed()

    async def _serve(self, reader, writer) -> None:
        self.connections += 1
        self._writers.add(writer)
        parser = Frames(sysid=SYSID).mav
        parser.robust_parsing = True
        mav = self.frames.mav

        async def talk():
            boot_ms = 0
            while True:
                boot_ms += 50
                writer.write(self.frames.pack(mav.heartbeat_encode(2, 3, 1, 4, 4)))
                writer.write(self.frames.pack(mav.global_position_int_encode(
                    boot_ms, -353632610, 1491652300, 584000, 0, 0, 0, 0, 0)))
                await writer.drain()
                await asyncio.sleep(0.05)

        talker = asyncio.create_task(talk())
        try:
            while data := await reader.read(4096):
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() == "COMMAND_LONG":
                        writer.write(self.frames.pack(mav.command_ack_encode(msg.command, 0)))
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            talker.cancel()
            self._writers.discard(writer)
            writer.close()


def test_tcp_vehicle_link_drops_and_comes_back():
    async def run():
        fc = TcpArduCopter()
        port = await fc.start()
        vehicle = await Vehicle.connect(f"tcp://127.0.0.1:{port}", timeout_s=10)
        try:
            await vehicle.wait_for(lambda s: s.has_position and s.mode == "GUIDED", 5, "telemetry")
            await fc.stop()  # SITL goes away: the connection drops and nobody accepts
            await vehicle.wait_for(lambda s: not s.link_alive, 10, "link lost")
            await fc.start(port)  # back on the same port: the transport reconnects by itself
            await vehicle.wait_for(lambda s: s.link_alive, 10, "link back")
            assert fc.connections == 2 and vehicle.link.stats().reconnects == 1
        finally:
            await vehicle.close()
            await fc.stop()

    asyncio.run(run())
