"""A python-can-remote server on 127.0.0.1 for HIL runs, tests and benchmarks (ROS-free).

`python-can-remote <https://github.com/christiansandberg/python-can-remote>`_
serves one CAN channel over a WebSocket: every client is a
``can.Bus(interface='remote', channel='ws://127.0.0.1:PORT/')`` and the
server relays each frame to the other clients through its own bus (here
python-can's ``virtual`` bus, so separate processes share one virtual CAN
bus). :class:`RemoteCanServer` starts it as a child process bound to
127.0.0.1 only (never another interface), on a free port unless one is
given, waits until it accepts connections, and stops it::

    with RemoteCanServer() as server:      # python -m can_remote -i virtual -c hil -H 127.0.0.1 -p PORT
        bus = can.Bus(interface='remote', channel=server.url)

By hand (README, "HIL")::

    python -m can_remote -i virtual -c hil -H 127.0.0.1 -p 54701
    python -m powertrain_sim.can_plant --interface remote --channel ws://127.0.0.1:54701/
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

__all__ = ['RemoteCanServer', 'free_port', 'HOST']

#: the only address the project's servers bind
HOST = '127.0.0.1'


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


class RemoteCanServer:
    """``python -m can_remote`` as a child process on 127.0.0.1.

    Parameters
    ----------
    channel : str
        Channel of the server's own bus (-), e.g. the virtual bus name.
    interface : str
        The server's python-can interface: ``virtual`` (default; CI) or
        ``socketcan`` (a bench: the server then relays ``channel``, e.g.
        ``vcan0``, to its clients).
    port : int, optional
        TCP port; default a free one.
    log_file : path, optional
        Where the server's output goes (default discarded).
    start_timeout : float
        Wall seconds to wait for the server to accept connections.
    prefix : sequence of str
        Put before the command (e.g. ``['chrt', '-r', '60']``: the bus above the nodes that use it).
    """

    def __init__(self, channel: str = 'hil', interface: str = 'virtual', port: Optional[int] = None,
                 log_file: Optional[Path] = None, start_timeout: float = 20.0, prefix: Sequence[str] = ()):
        self.channel = channel
        self.interface = interface
        self.port = int(port) if port else free_port()
        if not 0 < self.port < 65536:
            raise ValueError(f'can_remote: port must be within 1..65535, got {port!r}')
        self.log_file = Path(log_file) if log_file else None
        self.start_timeout = float(start_timeout)
        self.prefix = [str(a) for a in prefix]
        self.proc: Optional[subprocess.Popen] = None
        self._log = None

    @property
    def url(self) -> str:
        """The channel of a ``remote`` client bus."""
        return f'ws://{HOST}:{self.port}/'

    def command(self) -> list:
        """The server's command line."""
        return self.prefix + [sys.executable, '-m', 'can_remote', '-i', self.interface, '-c', self.channel,
                '-H', HOST, '-p', str(self.port)]

    def start(self) -> 'RemoteCanServer':
        """Start the server and wait until it accepts a TCP connection; raises RuntimeError if not."""
        if self.proc is not None:
            return self
        if self.log_file is not None:
            self.log_file.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_file, 'w')
        out = self._log if self._log is not None else subprocess.DEVNULL
        self.proc = subprocess.Popen(self.command(), stdout=out, stderr=subprocess.STDOUT,
                                     env=dict(os.environ), start_new_session=True)
        end = time.monotonic() + self.start_timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                code = self.proc.returncode
                self.stop()
                raise RuntimeError(f'can_remote server exited with code {code} at start (port {self.port}'
                                   + (f', log {self.log_file}' if self.log_file else '') + ')')
            try:
                with socket.create_connection((HOST, self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f'can_remote server did not accept connections on {HOST}:{self.port} '
                           f'within {self.start_timeout:g} s')

    def alive(self) -> bool:
        """The server process is running."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> None:
        """Terminate the server (SIGTERM, then SIGKILL after ``timeout`` s)."""
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> 'RemoteCanServer':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
