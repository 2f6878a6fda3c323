#!/usr/bin/env python3
"""A REAL screenshot of rig's layout in Lichtblick (the open-source Foxglove Studio fork), connected
live to `rig run --live`, taken with headless Chromium.

Heavy and machine-specific: NOT part of .ci/run or the test suite. It needs
  * a built Lichtblick web app (its static files, e.g. lichtblick/web/.webpack): see
    docs/foxglove/README.md for the exact build steps;
  * Chromium (Debian: `apt-get install chromium`) and playwright-python (`pip install -e '.[screenshot]'`),
    which only drives that Chromium (no browser download);

    python tools/foxglove_screenshot.py --viewer /work/viewer/lichtblick/web/.webpack
        # → docs/img/foxglove_layout_lichtblick.png

What it does, all on 127.0.0.1: serves the viewer's files (index.html with the layout
docs/foxglove/rig-layout.lichtblick.json put in its default-layout slot), starts
`rig run --clock real --live 127.0.0.1:PORT --live-tune --live-wait 120 --duration D` (the embedded
simulated device), opens the viewer on `?ds=foxglove-websocket&ds.url=ws://127.0.0.1:PORT` in a fresh
Chromium profile, waits until the run has gone on for --at seconds, screenshots the page, then stops
everything it started. With --mcap FILE it opens that session file instead of connecting live.
"""
from __future__ import annotations

import argparse
import functools
import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "rig-layout.json"
LICHTBLICK_LAYOUT = ROOT / "docs" / "foxglove" / "rig-layout.lichtblick.json"
PLACEHOLDER = "/*LICHTBLICK_SUITE_DEFAULT_LAYOUT_PLACEHOLDER*/"   # Lichtblick's web index.html slot


def lichtblick_layout(foxglove_layout: dict) -> dict:
    """Foxglove's layout → Lichtblick's: the same panels and config, but Lichtblick keeps a panel's
    user title under `lichtblickPanelTitle` instead of `foxglovePanelTitle`."""
    configs = {}
    for panel_id, cfg in foxglove_layout["configById"].items():
        cfg = dict(cfg)
        if "foxglovePanelTitle" in cfg:
            cfg["lichtblickPanelTitle"] = cfg.pop("foxglovePanelTitle")
        configs[panel_id] = cfg
    return {**foxglove_layout, "configById": configs}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ViewerHandler(http.server.SimpleHTTPRequestHandler):
    """Static files of the built viewer; index.html gets the layout in its default-layout slot
    (what Lichtblick's Docker image does with /lichtblick/default-layout.json)."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".wasm": "application/wasm",
                      ".js": "text/javascript"}

    def __init__(self, *args, layout_json: str, extra_files: dict[str, Path], **kwargs):
        self.layout_json, self.extra_files = layout_json, extra_files
        super().__init__(*args, **kwargs)

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            html = (Path(self.directory) / "index.html").read_text()
            if PLACEHOLDER not in html:
                self.send_error(500, "index.html has no default-layout slot: not a Lichtblick web build?")
                return
            self._send(html.replace(PLACEHOLDER, self.layout_json).encode(), "text/html")
        elif path in self.extra_files:
            self._send(self.extra_files[path].read_bytes(), "application/octet-stream")
        else:
            super().do_GET()

    def _send(self, body: bytes, ctype: str) -> None:
        self.send_response(200)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args) -> None:      # quiet: the viewer loads hundreds of files
        pass


def serve(viewer: Path, layout: dict, extra_files: dict[str, Path]) -> tuple[http.server.ThreadingHTTPServer, int]:
    handler = functools.partial(ViewerHandler, directory=str(viewer), layout_json=json.dumps(layout),
                                extra_files=extra_files)
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, httpd.server_address[1]


def _place(cpu: int | None, nice: int) -> None:
    """Pin to ``cpu`` and renice (best effort): on a small shared machine the browser's software
    rendering otherwise steals the 1 kHz loop's core and the simulated amplifier's 20 ms watchdog trips."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    try:
        os.nice(nice - os.nice(0))
        if nice > 0:         # the browser: CPU only when nothing else wants it
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except OSError:
        pass


def _stop(rig: subprocess.Popen) -> None:
    """SIGTERM = Ctrl-C (rig stops safely and writes its summary); the whole group if it hangs."""
    if rig.poll() is None:
        rig.send_signal(signal.SIGTERM)
    try:
        out, err = rig.communicate(timeout=180)     # a pending --live-wait holds the signal back
    except subprocess.TimeoutExpired:
        os.killpg(rig.pid, signal.SIGKILL)
        out, err = rig.communicate()
    for line in out.strip().splitlines()[:5]:
        print("rig:", line, file=sys.stderr)
    if rig.returncode not in (0, 128 + signal.SIGTERM, -signal.SIGTERM):
        print(f"rig run exited {rig.returncode}: {err.strip()[-500:]}", file=sys.stderr)


def shrink_png(path: Path, limit: int) -> None:
    """Quantise to 256 colours if the PNG is over ``limit`` bytes (a UI screenshot loses nothing visible)."""
    if path.stat().st_size <= limit:
        return
    from PIL import Image
    img = Image.open(path).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    img.save(path, optimize=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--viewer", type=Path, help="built Lichtblick web dir (has index.html)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "foxglove_layout_lichtblick.png")
    ap.add_argument("--duration", type=float, default=60.0, help="s of control (real clock)")
    ap.add_argument("--at", type=float, default=12.0, help="screenshot this many s after the page loads")
    ap.add_argument("--mcap", type=Path, help="open this session file instead of a live run")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="passed to rig run")
    ap.add_argument("--rig-cpu", type=int, default=0, help="pin rig to this CPU (-1: do not pin)")
    ap.add_argument("--browser-cpu", type=int, default=1, help="pin the browser to this CPU (-1: do not pin)")
    ap.add_argument("--size", default="1600x1000", help="window WIDTHxHEIGHT")
    ap.add_argument("--write-layout", action="store_true",
                    help=f"only (re)write {LICHTBLICK_LAYOUT.relative_to(ROOT)} from {LAYOUT.relative_to(ROOT)}")
    args = ap.parse_args()

    layout = lichtblick_layout(json.loads(LAYOUT.read_text()))
    if args.write_layout:
        LICHTBLICK_LAYOUT.write_text(json.dumps(layout, indent=2, ensure_ascii=False) + "\n")
        return 0
    if args.viewer is None or not (args.viewer / "index.html").is_file():
        print(f"foxglove_screenshot: {args.viewer}/index.html not found (pass the built viewer dir)", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    width, height = (int(v) for v in args.size.split("x"))
    if len(os.sched_getaffinity(0)) < 2:
        args.rig_cpu = args.browser_cpu = -1
    args.rig_cpu, args.browser_cpu = (None if c < 0 else c for c in (args.rig_cpu, args.browser_cpu))
    extra = {"/session.mcap": args.mcap} if args.mcap else {}
    httpd, http_port = serve(args.viewer, layout, extra)
    rig = None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            if args.mcap:
                url = f"http://127.0.0.1:{http_port}/?ds=remote-file&ds.url=http://127.0.0.1:{http_port}/session.mcap"
            else:
                ws_port = free_port()
                rig = subprocess.Popen(
                    [sys.executable, "-m", "rig.cli", "run", "--quiet", "--clock", "real", "--duration", str(args.duration),
                     "--live", f"127.0.0.1:{ws_port}", "--live-tune", "--live-wait", "120",
                     "--out", str(Path(tmp) / "live.mcap"), *(a for kv in args.set for a in ("--set", kv))],
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp, start_new_session=True,
                    preexec_fn=functools.partial(_place, args.rig_cpu, -10))
                url = f"http://127.0.0.1:{http_port}/?ds=foxglove-websocket&ds.url=ws://127.0.0.1:{ws_port}"
            _place(args.browser_cpu, 19)     # this process: the browser and its driver inherit it
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=args.chromium, headless=True,
                                             args=["--no-sandbox", "--disable-dev-shm-usage"])
                page = browser.new_page(viewport={"width": width, "height": height})
                alerts: list[str] = []
                page.on("console", lambda m: alerts.append(m.text[:200]) if "Player alert" in m.text else None)
                page.goto(url)
                t0 = time.monotonic()
                # the run starts when the viewer subscribes to /live/state (--live-wait): count from load
                while time.monotonic() - t0 < args.at:
                    if rig is not None and rig.poll() is not None:
                        break
                    page.wait_for_timeout(250)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out))
                browser.close()
            for a in dict.fromkeys(alerts):
                print("viewer:", a, file=sys.stderr)
        finally:
            httpd.shutdown()
            if rig is not None:
                _stop(rig)
    shrink_png(args.out, 500_000)
    print(f"{args.out}  {args.out.stat().st_size // 1000} kB  (viewer: {url})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
