"""A test fixture for the remote-detector tests: a raw listening socket that misbehaves as told
(``from remote_fakes import RawServer``: pytest puts ``tests/`` on ``sys.path``)."""

from __future__ import annotations

import socket
import threading


class RawServer:
    """A listening socket whose connections go to ``handler(conn)`` (for misbehaving servers)."""

    def __init__(self, handler):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self.handler = handler
        self.conns = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            threading.Thread(target=self._one, args=(conn,), daemon=True).start()

    def _one(self, conn):
        try:
            self.handler(conn)
        except OSError:
            pass

    def close(self):
        self.sock.close()
        for c in self.conns:
            try:
                c.close()
            except OSError:
                pass
