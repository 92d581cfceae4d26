"""MavlinkLink over real sockets, a real TCP server and a real pseudo-terminal."""

import asyncio
import os
import time

import pytest

from agent.vehicle.link import MavlinkLink
from tests.vehicle.mavpeer import Frames, UdpPeer, free_udp_port

KEY = bytes(range(32))


def _now_stamp() -> int:
    return int((time.time() - 1420070400) * 100_000)  # signing time: 10 us units since 2015


async def _until(predicate, timeout_s=5.0):
    async def _poll():
        while not predicate():
            await asyncio.sleep(0.005)
    await asyncio.wait_for(_poll(), timeout_s)


def _collect(link, msg_type="HEARTBEAT"):
    got = []
    link.add_handler(msg_type, got.append)
    return got


def test_udpout_sends_first_and_hears_the_answer():
    async def run():
        peer = await UdpPeer.open()
        link = MavlinkLink(f"udpout://127.0.0.1:{peer.port}")
        got = _collect(link)
        await link.open()
        try:
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            ours = await peer.wait_for("HEARTBEAT")
            assert ours.get_srcSystem() == 245 and ours.get_srcComponent() == 191
            assert peer.raw[0][0] == 0xFD  # MAVLink 2 on the wire, with no environment switch
            peer.transport.sendto(Frames(sysid=7).heartbeat(), peer.addrs[0])
            await _until(lambda: got)
            assert got[0].get_srcSystem() == 7
            assert link.stats().frames_in == 1 and link.stats().frames_out == 1
        finally:
            await link.close()
            peer.close()
    asyncio.run(run())


def test_bad_frames_are_counted_and_never_stop_the_link():
    async def run():
        peer = await UdpPeer.open()
        link = MavlinkLink(f"udpout://127.0.0.1:{peer.port}")
        got = _collect(link)

        def boom(msg):
            raise RuntimeError("handler bug")
        link.add_handler("HEARTBEAT", boom)
        await link.open()
        try:
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            await peer.wait_for("HEARTBEAT")
            addr = peer.addrs[0]
            good = Frames(sysid=1).heartbeat()
            corrupt = bytearray(good)
            corrupt[-1] ^= 0xFF  # CRC
            for junk in (b"\x00garbage" * 10, good[:7], bytes(corrupt), b"\xfd" + b"\xff" * 300):
                peer.transport.sendto(junk, addr)
            peer.transport.sendto(Frames(sysid=1).heartbeat(), addr)
            await _until(lambda: got)
            stats = link.stats()
            assert len(got) == 1  # only the valid frame came through
            assert stats.bad_frames >= 4
            assert stats.handler_errors == 1
        finally:
            await link.close()
            peer.close()
    asyncio.run(run())


def test_udpin_answers_whoever_sent_the_latest_valid_frame():
    async def run():
        port = free_udp_port()
        link = MavlinkLink(f"udpin://127.0.0.1:{port}")
        got = _collect(link)
        await link.open()
        first, second = await UdpPeer.open(), await UdpPeer.open()
        try:
            assert not link.connected and not link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            first.transport.sendto(b"noise", ("127.0.0.1", port))  # invalid: does not make a peer
            first.transport.sendto(Frames().heartbeat(), ("127.0.0.1", port))
            await _until(lambda: got)
            assert link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            await first.wait_for("HEARTBEAT")
            # the vehicle restarts and sends from a new port: answers follow it
            second.transport.sendto(Frames().heartbeat(), ("127.0.0.1", port))
            await _until(lambda: len(got) == 2)
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            await second.wait_for("HEARTBEAT")
            assert len(first.received) == 1
            assert link.stats().reconnects == 1
        finally:
            await link.close()
            first.close()
            second.close()
    asyncio.run(run())


def test_tcp_reconnects_after_the_server_drops_the_connection():
    async def run():
        connections = []

        async def serve(reader, writer):
            connections.append(writer)
            writer.write(Frames(sysid=3).heartbeat())
            await writer.drain()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = MavlinkLink(f"tcp://127.0.0.1:{port}")
        got = _collect(link)
        await link.open()
        try:
            await _until(lambda: len(got) == 1)
            connections[0].close()  # the vehicle side drops us
            await _until(lambda: len(got) == 2)  # reconnected, and the new stream parses
            assert len(connections) == 2 and link.stats().reconnects == 1
            assert link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
        finally:
            await link.close()
            server.close()
            await server.wait_closed()
    asyncio.run(run())


def test_serial_link_over_a_pseudo_terminal():
    async def run():
        master, slave = os.openpty()
        name = os.ttyname(slave)
        link = MavlinkLink(f"serial://{name}:57600")
        got = _collect(link)
        await link.open()
        try:
            await _until(lambda: link.connected)
            frame = Frames(sysid=9).heartbeat()
            os.write(master, frame[:5])  # a byte stream: frames may arrive in pieces
            os.write(master, frame[5:] + Frames(sysid=9).heartbeat())
            await _until(lambda: len(got) == 2)
            assert got[0].get_srcSystem() == 9
            assert link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            data = await asyncio.get_running_loop().run_in_executor(None, os.read, master, 64)
            assert data[0] == 0xFD
        finally:
            await link.close()
            os.close(master)
            os.close(slave)
    asyncio.run(run())


def test_signing_required_refuses_unsigned_and_wrongly_signed_frames():
    async def run():
        peer = await UdpPeer.open(key=KEY)
        link = MavlinkLink(f"udpout://127.0.0.1:{peer.port}", signing_key=KEY)
        got = _collect(link)
        await link.open()
        try:
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            ours = await peer.wait_for("HEARTBEAT")
            assert ours._signed  # the peer verified our signature with the shared key
            addr = peer.addrs[0]
            peer.transport.sendto(Frames(sysid=1).heartbeat(), addr)  # unsigned
            peer.transport.sendto(Frames(sysid=1, key=bytes(32), timestamp=_now_stamp()).heartbeat(), addr)  # wrong key
            peer.transport.sendto(Frames(sysid=1, key=KEY, timestamp=_now_stamp()).heartbeat(), addr)
            await _until(lambda: got)
            assert len(got) == 1 and got[0]._signed
            assert link.stats().refused_signature == 2
        finally:
            await link.close()
            peer.close()
    asyncio.run(run())


def test_a_forged_future_timestamp_cannot_lock_out_the_genuine_sender():
    async def run():
        peer = await UdpPeer.open()
        link = MavlinkLink(f"udpout://127.0.0.1:{peer.port}", signing_key=KEY)
        got = _collect(link)
        await link.open()
        try:
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            await peer.wait_for("HEARTBEAT")
            addr = peer.addrs[0]
            forger = Frames(sysid=1, key=b"\x01" * 32, timestamp=2**47)  # same stream, far future
            peer.transport.sendto(forger.heartbeat(), addr)
            peer.transport.sendto(Frames(sysid=1, key=KEY, timestamp=_now_stamp()).heartbeat(), addr)
            await _until(lambda: got)
            assert link.stats().refused_signature == 1
        finally:
            await link.close()
            peer.close()
    asyncio.run(run())


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError, match="32"):
        MavlinkLink("udpout://127.0.0.1:14560", signing_key=b"short")


def test_signing_key_files_raw_or_hex(tmp_path):
    from agent.vehicle.errors import VehicleError
    from agent.vehicle.link import load_signing_key

    (tmp_path / "raw.key").write_bytes(KEY)
    (tmp_path / "hex.key").write_text(KEY.hex() + "\n")
    (tmp_path / "bad.key").write_bytes(b"too short")
    assert load_signing_key(tmp_path / "raw.key") == KEY
    assert load_signing_key(tmp_path / "hex.key") == KEY
    with pytest.raises(VehicleError, match="32 raw bytes"):
        load_signing_key(tmp_path / "bad.key")
    with pytest.raises(VehicleError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


def test_fuzzed_datagrams_never_stop_the_link():
    """Seeded random bytes and mutated valid frames (flipped bytes, cut, spliced): the link
    counts them and still delivers the next valid frame."""
    import random

    async def run():
        rng = random.Random(4)
        peer = await UdpPeer.open()
        link = MavlinkLink(f"udpout://127.0.0.1:{peer.port}", signing_key=None)
        got = _collect(link, "GLOBAL_POSITION_INT")
        await link.open()
        try:
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            await peer.wait_for("HEARTBEAT")
            addr = peer.addrs[0]
            frames = Frames(sysid=1)
            valid = frames.pack(frames.mav.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9))
            for i in range(400):
                kind = rng.randrange(4)
                if kind == 0:
                    data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
                elif kind == 1:
                    data = bytearray(valid)
                    for _ in range(rng.randrange(1, 4)):
                        data[rng.randrange(len(data))] = rng.randrange(256)
                elif kind == 2:
                    data = valid[: rng.randrange(1, len(valid))]
                else:
                    data = valid[rng.randrange(1, len(valid)):] + valid[: rng.randrange(1, len(valid))]
                peer.transport.sendto(bytes(data), addr)
                if i % 25 == 0:
                    await asyncio.sleep(0.005)  # let the receiver drain: a full socket drops datagrams
            before = len(got)

            async def resend_until_heard():  # as telemetry streams are
                while len(got) == before:
                    peer.transport.sendto(valid, addr)
                    await asyncio.sleep(0.05)
            await asyncio.wait_for(resend_until_heard(), 5)
            assert got[-1].lat == 2 and got[-1].hdg == 9
            assert link.stats().bad_frames > 100
        finally:
            await link.close()
            peer.close()

    asyncio.run(run())
