"""A virtual null-modem cable: two pseudo-terminals joined by a copying thread (Linux/macOS).

One program opens `a_path`, the other `b_path`, each as an ordinary serial port; bytes written to
one arrive at the other. `cut()` pulls the cable (bytes are dropped), `close()` ends it. Used to
run Modbus RTU/ASCII between the emulator and a client without hardware; a pty carries 8N1 only.
"""

from __future__ import annotations

import os
import selectors
import threading
import tty


class PtyPair:
    """Two pty slaves (`a_path`, `b_path`) cross-connected; a context manager."""

    def __init__(self):
        self._masters: list[int] = []
        self._slaves: list[int] = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)
            self._masters.append(master)
            self._slaves.append(slave)
        self.a_path, self.b_path = (os.ttyname(fd) for fd in self._slaves)
        self._connected = threading.Event()
        self._connected.set()
        self._running = True
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._copy, name="pty-null-modem", daemon=True)
        self._thread.start()

    def _copy(self) -> None:
        with selectors.DefaultSelector() as selector:
            for index, master in enumerate(self._masters):
                selector.register(master, selectors.EVENT_READ, self._masters[1 - index])
            selector.register(self._wake_r, selectors.EVENT_READ, None)
            while self._running:
                for key, _ in selector.select():
                    if key.data is None:
                        return
                    try:
                        data = os.read(key.fd, 4096)
                    except OSError:
                        continue  # no process holds the slave open yet
                    if self._connected.is_set():
                        os.write(key.data, data)

    def cut(self) -> None:
        """Pull the cable: from now on bytes in either direction are lost."""
        self._connected.clear()

    def reconnect(self) -> None:
        """Plug the cable back in."""
        self._connected.set()

    def close(self) -> None:
        """Stop the copying thread and close every descriptor."""
        if not self._running:
            return
        self._running = False
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5)
        for fd in (*self._masters, *self._slaves, self._wake_r, self._wake_w):
            os.close(fd)

    def __enter__(self) -> PtyPair:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
