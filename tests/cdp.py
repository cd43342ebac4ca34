"""A small Chrome DevTools Protocol client for the browser tests (headless Chromium).

    with Chromium() as browser:
        page = browser.open_page()
        page.navigate(path.as_uri())
        problems = page_problems(page, expected_images=5)
        page.screenshot(out_png)

:class:`Chromium` starts ``/usr/bin/chromium --headless`` on a fresh profile
with ``--remote-debugging-port=0``, reads the ``DevTools listening on
ws://...`` line from its stderr and talks to it over that WebSocket
(``websocket-client``). A page is a target attached with a flat session
(domains Target, Page, Runtime, Log); the page's uncaught exceptions
(``Runtime.exceptionThrown``), console errors (``Runtime.consoleAPICalled``)
and log errors (``Log.entryAdded``: failed loads, CSP violations) are
collected from the moment the page is opened. The browser (its whole
process group) is always killed on exit, and its profile removed.
"""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional

import websocket

__all__ = ['CHROMIUM', 'Chromium', 'Page', 'CDPError', 'page_problems']

CHROMIUM = '/usr/bin/chromium'
FLAGS = ('--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
         '--disable-background-networking', '--disable-component-update', '--disable-sync')
_LISTENING = re.compile(r'DevTools listening on (ws://\S+)')


class CDPError(RuntimeError):
    """The browser answered a command with an error, or did not answer in time."""


class _Connection:
    """One WebSocket to the browser: numbered commands, events kept in arrival order."""

    def __init__(self, url: str, timeout: float):
        self.ws = websocket.create_connection(url, timeout=timeout, suppress_origin=True)
        self.timeout = timeout
        self.events: list = []
        self._id = 0

    def _recv(self, deadline: float) -> dict:
        left = deadline - time.monotonic()
        if left <= 0:
            raise CDPError('no message from the browser in time')
        self.ws.settimeout(left)
        try:
            msg = json.loads(self.ws.recv())
        except websocket.WebSocketTimeoutException:
            raise CDPError('no message from the browser in time') from None
        if 'method' in msg:
            self.events.append(msg)
        return msg

    def send(self, method: str, params: Optional[dict] = None, session: Optional[str] = None,
             timeout: Optional[float] = None) -> dict:
        """Run one command and return its result (CDPError on an error answer or a timeout)."""
        self._id += 1
        msg = {'id': self._id, 'method': method, 'params': params or {}}
        if session:
            msg['sessionId'] = session
        self.ws.send(json.dumps(msg))
        deadline = time.monotonic() + (timeout or self.timeout)
        while True:
            answer = self._recv(deadline)
            if answer.get('id') == self._id:
                if 'error' in answer:
                    raise CDPError(f'{method}: {answer["error"]}')
                return answer.get('result', {})

    def wait_event(self, method: str, session: Optional[str] = None, after: int = 0,
                   timeout: Optional[float] = None) -> dict:
        """The first event ``method`` (of ``session``) from index ``after`` of :attr:`events` on, waiting for it."""
        deadline = time.monotonic() + (timeout or self.timeout)
        k = after
        while True:
            while k < len(self.events):
                ev = self.events[k]
                k += 1
                if ev['method'] == method and (session is None or ev.get('sessionId') == session):
                    return ev
            self._recv(deadline)

    def close(self) -> None:
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001 - the browser may be gone already
            pass


class Page:
    """A page target with its flat session; Page, Runtime and Log enabled."""

    def __init__(self, conn: _Connection, target_id: str, session: str):
        self.conn, self.target_id, self.session = conn, target_id, session
        for domain in ('Page', 'Runtime', 'Log'):
            self.send(f'{domain}.enable')

    def send(self, method: str, params: Optional[dict] = None, timeout: Optional[float] = None) -> dict:
        """A command in this page's session."""
        return self.conn.send(method, params, self.session, timeout)

    def navigate(self, url: str, timeout: float = 30.0) -> None:
        """Load ``url`` and wait for its load event (images included)."""
        mark = len(self.conn.events)
        result = self.send('Page.navigate', {'url': url}, timeout)
        if result.get('errorText'):
            raise CDPError(f'navigate {url}: {result["errorText"]}')
        self.conn.wait_event('Page.loadEventFired', self.session, after=mark, timeout=timeout)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression (returned by value; CDPError if it throws)."""
        r = self.send('Runtime.evaluate', {'expression': expression, 'returnByValue': True, 'awaitPromise': True})
        if 'exceptionDetails' in r:
            raise CDPError(f'evaluate {expression[:60]!r}: {r["exceptionDetails"].get("text")}')
        return r['result'].get('value')

    def errors(self) -> list:
        """The page's uncaught exceptions, console errors and log errors so far, as lines."""
        out = []
        for ev in self.conn.events:
            if ev.get('sessionId') != self.session:
                continue
            p = ev.get('params', {})
            if ev['method'] == 'Runtime.exceptionThrown':
                d = p.get('exceptionDetails', {})
                desc = (d.get('exception') or {}).get('description') or d.get('text')
                out.append(f'exception: {desc} (line {d.get("lineNumber")})')
            elif ev['method'] == 'Runtime.consoleAPICalled' and p.get('type') in ('error', 'assert'):
                args = ' '.join(str(a.get('value', a.get('description', ''))) for a in p.get('args', []))
                out.append(f'console.{p["type"]}: {args}')
            elif ev['method'] == 'Log.entryAdded' and p.get('entry', {}).get('level') == 'error':
                e = p['entry']
                out.append(f'log {e.get("source")}: {e.get("text")} {e.get("url", "")}'.rstrip())
        return out

    def screenshot(self, path: Path, max_height: int = 16000) -> Path:
        """A PNG of the whole page (up to ``max_height`` CSS pixels) written to ``path``."""
        m = self.send('Page.getLayoutMetrics')
        size = m.get('cssContentSize') or m['contentSize']
        clip = {'x': 0, 'y': 0, 'width': float(size['width']), 'height': float(min(size['height'], max_height)),
                'scale': 1}
        r = self.send('Page.captureScreenshot', {'format': 'png', 'captureBeyondViewport': True, 'clip': clip},
                      timeout=60)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(r['data']))
        return path


class Chromium:
    """Headless Chromium with a fresh profile, driven over the DevTools protocol (a context manager)."""

    def __init__(self, binary: str = CHROMIUM, timeout: float = 30.0, window: tuple = (1280, 1024)):
        self.binary, self.timeout, self.window = binary, timeout, window
        self.proc: Optional[subprocess.Popen] = None
        self.conn: Optional[_Connection] = None
        self.tmp: Optional[Path] = None

    def __enter__(self) -> 'Chromium':
        self.tmp = Path(tempfile.mkdtemp(prefix='cdp-chromium-'))
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def _start(self) -> None:
        log = self.tmp / 'stderr.log'
        args = [self.binary, *FLAGS, f'--user-data-dir={self.tmp / "profile"}', '--remote-debugging-port=0',
                f'--window-size={self.window[0]},{self.window[1]}', 'about:blank']
        with open(log, 'wb') as err:
            # its own process group: the renderer and helper processes go with it
            self.proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                         start_new_session=True)
        deadline = time.monotonic() + self.timeout
        while True:
            m = _LISTENING.search(log.read_text(errors='replace'))
            if m:
                break
            if self.proc.poll() is not None or time.monotonic() > deadline:
                tail = log.read_text(errors='replace')[-2000:]
                state = f'exited with {self.proc.returncode}' if self.proc.poll() is not None else \
                    f'no DevTools line within {self.timeout:g} s'
                raise CDPError(f'{self.binary}: {state}; stderr: {tail}')
            time.sleep(0.05)
        self.conn = _Connection(m.group(1), self.timeout)

    def open_page(self) -> Page:
        """A new page target, attached with a flat session."""
        target = self.conn.send('Target.createTarget', {'url': 'about:blank'})['targetId']
        session = self.conn.send('Target.attachToTarget', {'targetId': target, 'flatten': True})['sessionId']
        return Page(self.conn, target, session)

    def close(self) -> None:
        """Close the connection, kill the browser's process group, remove the profile."""
        if self.conn is not None:
            self.conn.close()
            self.conn = None
        if self.proc is not None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                if not _signal_group(self.proc.pid, sig) or _group_gone(self.proc, 5.0):
                    break
            self.proc = None
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


def _signal_group(pgid: int, sig: int) -> bool:
    """Send ``sig`` to the browser's process group; False when the group is gone."""
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        return False
    return True


def _group_gone(proc: subprocess.Popen, timeout: float) -> bool:
    """Reap the browser and wait until no process of its group is left (True), at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        return False
    while time.monotonic() < deadline:
        if not _live_in_group(proc.pid):
            return True
        time.sleep(0.05)
    return False


def _live_in_group(pgid: int) -> bool:
    """Whether a process of group ``pgid`` still runs (zombies, dead and waiting for init, do not count)."""
    if not os.path.isdir('/proc/self'):
        return _signal_group(pgid, 0)
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as f:
                fields = f.read().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] not in ('Z', 'X'):
            return True
    return False


#: per image: loaded (complete with a width), its size and the start of its URL
_IMAGES_JS = ('JSON.stringify(Array.from(document.images).map(i => ({complete: i.complete, '
              'width: i.naturalWidth, height: i.naturalHeight, src: i.src.slice(0, 40)})))')


def page_problems(page: Page, expected_images: Optional[int] = None) -> list:
    """What is wrong with a loaded page, as lines ([] when nothing).

    Every image must be ``complete`` with ``naturalWidth > 0``, there must be
    ``expected_images`` of them (when given), the document must be complete,
    no resource may have been fetched from the network or another file
    (Resource Timing entries), and the page must have thrown no exception
    and logged no console or log error (:meth:`Page.errors`).
    """
    out = []
    if page.evaluate('document.readyState') != 'complete':
        out.append('document not completely loaded')
    images = json.loads(page.evaluate(_IMAGES_JS))
    for k, im in enumerate(images):
        if not im['complete'] or im['width'] <= 0:
            out.append(f'image {k} ({im["src"]}...) not loaded: complete={im["complete"]}, '
                       f'naturalWidth={im["width"]}')
    if expected_images is not None and len(images) != expected_images:
        out.append(f'{len(images)} images on the page, expected {expected_images}')
    fetched = page.evaluate("performance.getEntriesByType('resource').map(e => e.name)")
    out += [f'resource fetched: {name}' for name in fetched or []]
    out += page.errors()
    return out
