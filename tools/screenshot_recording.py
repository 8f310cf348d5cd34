"""Screenshots of a rerun recording as a person sees it: the web viewer in headless Chromium (developer tool).

    .venv/bin/python tools/screenshot_recording.py out/chair/recording.rrd --out /tmp/shots \
        [--times 0,30,end] [--size 1600x1000] [--settle 8]

Serves FILE.rrd with rerun's own web viewer (`rerun FILE.rrd --serve-web`, bound to 127.0.0.1, no network
needed), opens it in headless Chromium (Debian's `chromium`; software rasteriser) and writes
`opened.png` (the viewer as it opens the file) and one `t_<seconds>s.png` per requested `sim_time`. The
time cursor is set the way a person does it: a double click on the time field of the time panel, the time
typed in, Enter. It is not used by the tests or CI; it needs `apt-get install -y chromium`.

Chromium is driven over the DevTools protocol with a minimal WebSocket client (standard library only).
`--times` takes seconds, `start`, `mid` and `end` (the recording's own sim_time range); default start,mid,end.
Exit code 2 with one line on stderr when chromium is missing or the file is not a recording.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
PAUSE_BLUE = (24, 106, 221)  # the pressed play/pause button at the left of the time panel's bar
# The time field: in the expanded time panel right of the timeline name and the speed (pixels from the
# left); in the collapsed one (a bar at the bottom of the window) at the bar's right end.
TIME_FIELD_X_EXPANDED = 390
TIME_FIELD_FROM_RIGHT_COLLAPSED = 100


class ToolError(Exception):
    pass


def find_chromium() -> str:
    for name in (os.environ.get("CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    raise ToolError("chromium is not installed (Debian: apt-get install -y chromium; or set CHROMIUM=/path)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(what: str, check, timeout: float, every: float = 0.25):
    end = time.monotonic() + timeout
    while True:
        try:
            value = check()
            if value:
                return value
        except (OSError, ValueError):
            pass
        if time.monotonic() > end:
            raise ToolError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(every)


def stop(proc: subprocess.Popen) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=10)
            break
        except subprocess.TimeoutExpired:
            continue


def sim_time_range(path: Path) -> tuple[float, float]:
    """(first, last) sim_time in seconds over every timed chunk of the recording."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    lo, hi = float("inf"), float("-inf")
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        b = chunk.to_record_batch()
        if "sim_time" in b.schema.names and b.num_rows:
            t = b.column("sim_time").cast(pa.int64()).to_numpy()
            lo, hi = min(lo, t.min() * 1e-9), max(hi, t.max() * 1e-9)
    if lo > hi:
        raise ToolError(f"{path}: no data on the sim_time timeline")
    return lo, hi


def parse_times(spec: str, lo: float, hi: float) -> list[float]:
    named = {"start": lo, "mid": (lo + hi) / 2, "end": hi}
    out = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        try:
            out.append(named[item] if item in named else float(item))
        except ValueError:
            raise ToolError(f"--times {spec!r}: {item!r} is not a number, start, mid or end") from None
    return out


# --------------------------------------------------------------------------- DevTools over a WebSocket


class DevTools:
    """Just enough of RFC 6455 and the Chrome DevTools protocol: send a command, wait for its answer."""

    def __init__(self, ws_url: str):
        u = urllib.parse.urlparse(ws_url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ToolError("DevTools closed the connection during the handshake")
            head += chunk
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise ToolError(f"DevTools refused the WebSocket: {head.splitlines()[0]!r}")
        self.buf = head.split(b"\r\n\r\n", 1)[1]
        self.next_id = 0

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ToolError("DevTools closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _send_frame(self, payload: bytes, opcode: int = 1) -> None:
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def _recv_message(self) -> str:
        data = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            payload = self._read(n)
            opcode = b0 & 0x0F
            if opcode == 9:  # ping
                self._send_frame(payload, opcode=10)
                continue
            if opcode == 8:
                raise ToolError("DevTools closed the connection")
            data += payload
            if b0 & 0x80:
                return data.decode()

    def call(self, method: str, **params):
        self.next_id += 1
        self._send_frame(json.dumps({"id": self.next_id, "method": method, "params": params}).encode())
        while True:
            msg = json.loads(self._recv_message())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise ToolError(f"DevTools {method}: {msg['error'].get('message')}")
                return msg.get("result", {})

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r.get("result", {}).get("value")

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def click(self, x: float, y: float, count: int = 1) -> None:
        self.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)
        for c in range(1, count + 1):
            for kind in ("mousePressed", "mouseReleased"):
                self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=c)
            time.sleep(0.05)

    def key(self, key: str, code: str, vk: int, text: str = "", modifiers: int = 0) -> None:
        down = dict(type="keyDown", key=key, code=code, windowsVirtualKeyCode=vk, modifiers=modifiers)
        if text:
            down.update(text=text, unmodifiedText=text)
        self.call("Input.dispatchKeyEvent", **down)
        self.call("Input.dispatchKeyEvent", type="keyUp", key=key, code=code, windowsVirtualKeyCode=vk,
                  modifiers=modifiers)

    def type_text(self, text: str) -> None:
        self.call("Input.insertText", text=text)  # one event: the viewer renders a frame per event


# --------------------------------------------------------------------------- the viewer


def time_field(png: bytes) -> tuple[int, int] | None:
    """(x, y) of the time field in the time panel's bar, found by the pressed (blue) play/pause button at the
    bar's left end; None if there is no such button."""
    from PIL import Image

    im = Image.open(io.BytesIO(png)).convert("RGB")
    w, h = im.size
    x = 26
    rows = [y for y in range(h) if all(abs(a - b) <= 12 for a, b in zip(im.getpixel((x, y)), PAUSE_BLUE))]
    if not rows:
        return None
    # the lowest run of blue rows (the recording's own blue, if any, sits in the 3D view above it)
    run = [rows[-1]]
    for y in reversed(rows[:-1]):
        if y != run[-1] - 1:
            break
        run.append(y)
    if len(run) < 8:
        return None
    y = (run[0] + run[-1]) // 2
    collapsed = y > h - 40
    return (w - TIME_FIELD_FROM_RIGHT_COLLAPSED if collapsed else TIME_FIELD_X_EXPANDED), y


def set_time(dt: DevTools, seconds: float) -> None:
    """Move the time cursor as a person does: double click the time field, type the time, Enter."""
    at = time_field(dt.screenshot())
    if at is None:
        raise ToolError("cannot find the time panel (no pressed play/pause button at its left end)")
    dt.click(*at, count=2)
    time.sleep(0.3)
    dt.key("a", "KeyA", 65, modifiers=2)  # Ctrl+A: select the old time
    dt.type_text(f"{seconds:.3f}s")
    dt.key("Enter", "Enter", 13, text="\r")
    dt.call("Input.dispatchMouseEvent", type="mouseMoved", x=300, y=15)  # no hover tooltip in the shot


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file", type=Path, metavar="FILE.rrd")
    ap.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    ap.add_argument("--times", default="start,mid,end", help="sim_time positions: seconds, start, mid, end")
    ap.add_argument("--size", default="1600x1000", help="window size WIDTHxHEIGHT")
    ap.add_argument("--settle", type=float, default=15.0, help="seconds to let the viewer load the file")
    args = ap.parse_args(argv)
    try:
        return run(args)
    except ToolError as exc:
        print(f"screenshot_recording: {exc}", file=sys.stderr)
        return 2


def run(args) -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from opl.commands.view import rerun_command

    chromium = find_chromium()
    path = args.file
    if path.suffix.lower() != ".rrd" or not path.is_file():
        raise ToolError(f"{path}: no such rerun recording (want an existing .rrd file)")
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ToolError(f"--size {args.size!r}: want WIDTHxHEIGHT, e.g. 1600x1000") from None
    lo, hi = sim_time_range(path)
    times = parse_times(args.times, lo, hi)
    args.out.mkdir(parents=True, exist_ok=True)

    web_port, grpc_port = free_port(), free_port()
    procs = []
    with tempfile.TemporaryDirectory(prefix="opl-shot-") as profile:
        try:
            server = subprocess.Popen(
                [*rerun_command(), str(path), "--serve-web", "--bind", "127.0.0.1",
                 "--web-viewer-port", str(web_port), "--port", str(grpc_port)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            )
            procs.append(server)
            wait_for("the rerun web viewer", lambda: urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2),
                     30)
            browser = subprocess.Popen(
                [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                 f"--window-size={width},{height}", "about:blank"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            )
            procs.append(browser)
            active = Path(profile) / "DevToolsActivePort"
            port = wait_for("chromium's DevTools port", lambda: active.read_text().split("\n")[0].strip(), 30)
            pages = wait_for(
                "a chromium page",
                lambda: [p for p in json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2))
                         if p.get("type") == "page"],
                30,
            )
            dt = DevTools(pages[0]["webSocketDebuggerUrl"])
            dt.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                    mobile=False)
            source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
            dt.call("Page.navigate", url=f"http://127.0.0.1:{web_port}/?persist=0&hide_welcome_screen&url={source}")
            wait_for("the viewer to start", lambda: dt.evaluate("window._handle !== undefined"), 120, every=0.5)
            time.sleep(args.settle)
            if dt.evaluate("window._handle.has_panicked()"):
                raise ToolError(f"the viewer crashed: {dt.evaluate('window._handle.panic_message()')}")
            written = []
            shot = args.out / "opened.png"
            shot.write_bytes(dt.screenshot())
            written.append(shot)
            for t in times:
                set_time(dt, t)
                time.sleep(2.0)
                shot = args.out / f"t_{t:.1f}s.png"
                shot.write_bytes(dt.screenshot())
                written.append(shot)
            for p in written:
                print(p)
            return 0
        finally:
            for p in reversed(procs):  # each started in a session of its own: end it with its children
                stop(p)


if __name__ == "__main__":
    sys.exit(main())
