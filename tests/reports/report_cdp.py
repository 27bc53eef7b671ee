"""A small Chrome DevTools Protocol client for the report tests (tornado's websocket client).

It loads one page in headless Chromium and records every network request the page makes, every
console message and every uncaught exception, until the load event (plus a short settle time).
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from omotion.reports.pdf import chromium_args


@dataclass
class PageLoad:
    requests: list[str] = field(default_factory=list)
    console: list[tuple[str, str]] = field(default_factory=list)  # (level, text)
    exceptions: list[str] = field(default_factory=list)
    loaded: bool = False


def _devtools_port(proc: subprocess.Popen, timeout_s: float) -> int:
    t0 = time.monotonic()
    pat = re.compile(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/")
    assert proc.stderr is not None
    while time.monotonic() - t0 < timeout_s:
        line = proc.stderr.readline()
        if not line:
            if proc.poll() is not None:
                break
            continue
        m = pat.search(line)
        if m:
            return int(m.group(1))
    raise RuntimeError("chromium did not report its DevTools port")


async def _drive(ws_url: str, page_url: str, timeout_s: float, settle_s: float) -> PageLoad:
    from tornado.websocket import websocket_connect

    out = PageLoad()
    conn = await websocket_connect(ws_url, max_message_size=64 << 20)
    msg_id = 0
    deadline = time.monotonic() + timeout_s

    async def send(method: str, params: dict | None = None) -> None:
        """Send a command and wait for its reply, so every domain is on before the page loads."""
        nonlocal msg_id
        msg_id += 1
        await conn.write_message(json.dumps({"id": msg_id, "method": method, "params": params or {}}))
        while True:
            raw = await asyncio.wait_for(conn.read_message(), timeout=max(0.1, deadline - time.monotonic()))
            if raw is None:
                raise RuntimeError("DevTools connection closed")
            ev = json.loads(raw)
            if ev.get("id") == msg_id:
                return
            handle(ev)

    settle_until = None

    def handle(ev: dict) -> None:
        nonlocal settle_until
        method, p = ev.get("method"), ev.get("params", {})
        if method == "Network.requestWillBeSent":
            out.requests.append(p["request"]["url"])
        elif method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            out.console.append((p.get("type", ""), text))
        elif method == "Log.entryAdded":
            e = p.get("entry", {})
            out.console.append((e.get("level", ""), e.get("text", "")))
        elif method == "Runtime.exceptionThrown":
            out.exceptions.append(json.dumps(p.get("exceptionDetails", {}))[:500])
        elif method == "Page.loadEventFired":
            out.loaded = True
            settle_until = time.monotonic() + settle_s

    for m in ("Network.enable", "Runtime.enable", "Log.enable", "Page.enable"):
        await send(m)
    await send("Page.navigate", {"url": page_url})
    while True:
        now = time.monotonic()
        end = settle_until if settle_until is not None else deadline
        if now >= end:
            break
        try:
            raw = await asyncio.wait_for(conn.read_message(), timeout=end - now)
        except TimeoutError:
            break
        if raw is None:
            break
        handle(json.loads(raw))
    conn.close()
    return out


def load_page(chromium: str, page: Path, *, timeout_s: float = 60.0, settle_s: float = 1.0) -> PageLoad:
    """Open ``page`` (a local file) in headless Chromium and record what it does."""
    with tempfile.TemporaryDirectory(prefix="omotion-cdp-", ignore_cleanup_errors=True) as profile:
        # the same command line as the PDF engine's (omotion.reports.pdf), plus the DevTools port
        cmd = [*chromium_args(chromium, profile), "--remote-debugging-port=0", "about:blank"]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            port = _devtools_port(proc, timeout_s)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                targets = json.loads(r.read())
            target = next(t for t in targets if t.get("type") == "page")
            return asyncio.run(
                _drive(target["webSocketDebuggerUrl"], page.resolve().as_uri(), timeout_s, settle_s)
            )
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
