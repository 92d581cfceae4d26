"""A TCP relay on loopback that can cut one process's link to the Zenoh router.

In a router swarm every link of a UAV to its neighbours runs over its one TCP connection to
the router, so an agent connected through a :class:`LinkCutter` loses all of them at once
when the relay is cut: :meth:`cut` shuts every relayed connection and refuses new ones
(accepted, then closed at once) until :meth:`restore`. That is a radio link going down and
coming back, not a process fault: the agent and its vehicle keep running.

Given ``delay_s``, every byte is held that long in each direction before it is passed on: a
link with latency (the kernel here has no netem), used between the routers of the multi-host
test (tests/multihost/), whose relays listen on the host's side of a namespace's veth link.
"""

from __future__ import annotations

import queue
import socket
import threading
import time

ACCEPT_POLL_S = 0.2  # how soon close() is noticed by the accept loop
CHUNK = 65536


class LinkCutter:
    def __init__(self, target_endpoint: str, *, listen_host: str = "127.0.0.1",
                 delay_s: float = 0.0) -> None:
        host, port = target_endpoint.split("/", 1)[1].rsplit(":", 1)
        self.target = (host, int(port))
        self.delay_s = delay_s
        self._listener = socket.create_server((listen_host, 0))
        self._listener.settimeout(ACCEPT_POLL_S)
        self.endpoint = f"tcp/{listen_host}:{self._listener.getsockname()[1]}"
        self._up = threading.Event()
        self._up.set()
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self._conns: set[socket.socket] = set()
        self.refused = 0
        self._thread = threading.Thread(target=self._accept_loop, name="link-cutter", daemon=True)
        self._thread.start()

    def cut(self) -> None:
        """Shut every relayed connection; refuse new ones until :meth:`restore`."""
        self._up.clear()
        with self._lock:
            conns, self._conns = self._conns, set()
        for conn in conns:
            _shut(conn)

    def restore(self) -> None:
        self._up.set()

    def close(self) -> None:
        self._closed.set()
        self.cut()
        self._thread.join(5)
        self._listener.close()

    def _accept_loop(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if not self._up.is_set():
                self.refused += 1
                _shut(client)
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=5)
            except OSError:
                _shut(client)
                continue
            upstream.settimeout(None)
            client.settimeout(None)
            with self._lock:
                self._conns.update((client, upstream))
            for src, dst in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        """Pass src's bytes to dst (after ``delay_s``) until either end closes; then both."""
        held: queue.Queue[tuple[float, bytes]] | None = None
        if self.delay_s > 0:
            held = queue.Queue()
            threading.Thread(target=self._deliver_late, args=(held, src, dst), daemon=True).start()
        try:
            while True:
                data = src.recv(CHUNK)
                if not data:
                    break
                if held is None:
                    dst.sendall(data)
                else:
                    held.put((time.monotonic() + self.delay_s, data))
        except OSError:
            pass
        finally:
            if held is None:
                self._drop(src, dst)
            else:
                held.put((0.0, b""))  # the end, once what is still held has gone

    def _deliver_late(self, held: queue.Queue[tuple[float, bytes]], src: socket.socket,
                      dst: socket.socket) -> None:
        try:
            while True:
                due_s, data = held.get()
                if not data:
                    break
                time.sleep(max(0.0, due_s - time.monotonic()))
                dst.sendall(data)
        except OSError:
            pass
        finally:
            self._drop(src, dst)

    def _drop(self, src: socket.socket, dst: socket.socket) -> None:
        with self._lock:
            self._conns.discard(src)
            self._conns.discard(dst)
        _shut(src)
        _shut(dst)


def _shut(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)  # wakes the pump blocked in recv()
    except OSError:
        pass
    sock.close()
