#!/usr/bin/env python3
"""A REAL screenshot of rig's Foxglove layout in Lichtblick (the open-source Foxglove Studio fork,
a Foxglove-WebSocket-protocol viewer), connected live to `rig run --live`, taken with headless Chromium.

Heavy and machine-specific: NOT part of .ci/run or the test suite. It needs
  * a built Lichtblick web app (its static files): tools/build_lichtblick.sh DIR builds one
    (→ DIR/lichtblick/web/.webpack);
  * Chromium (Debian: `apt-get install chromium`) and playwright-python (`pip install -e '.[screenshot]'`),
    which only drives that Chromium (no browser download).

    python tools/foxglove_screenshot.py --viewer DIR/lichtblick/web/.webpack
        # → docs/img/foxglove_layout_lichtblick.png

All on 127.0.0.1: it serves the viewer's files (index.html with docs/foxglove/rig-layout.lichtblick.json
in its default-layout slot, as Lichtblick's Docker image does), opens
`?ds=foxglove-websocket&ds.url=ws://127.0.0.1:PORT` in a fresh headless Chromium, lets the app load,
hides the left sidebar, then starts `rig run --clock real --duration 30 --live 127.0.0.1:PORT
--live-tune --live-wait 120` (the embedded simulated device; the run starts when the viewer
subscribes), sets trajectory.amplitude 0.1 → 0.12 through the Parameters panel 3 s in, screenshots
the page 25 s in, lets the run finish and prints rig's summary. The browser is pinned to the second
CPU at nice 19 (see --browser-cpu) so its software rendering disturbs the 1 kHz loop less; rig runs
on the other CPUs at nice -10 (with CAP_SYS_NICE). Until 2026-12-15 rig inherited the browser's CPU
pin (docs/live.md's earlier picture was made that way; the current one with this fix).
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

    def __init__(self, *args, layout_json: str, **kwargs):
        self.layout_json = layout_json
        super().__init__(*args, **kwargs)

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            html = (Path(self.directory) / "index.html").read_text()
            if PLACEHOLDER not in html:
                self.send_error(500, "index.html has no default-layout slot: not a Lichtblick web build?")
                return
            self._send(html.replace(PLACEHOLDER, self.layout_json).encode(), "text/html")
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


def serve(viewer: Path, layout: dict) -> tuple[http.server.ThreadingHTTPServer, int]:
    handler = functools.partial(ViewerHandler, directory=str(viewer), layout_json=json.dumps(layout))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, httpd.server_address[1]


def _place(cpus: set[int] | None, nice: int) -> None:
    """Pin to ``cpus`` and renice (best effort): on a small shared machine the browser's software
    rendering otherwise steals the 1 kHz loop's core and the simulated amplifier's 20 ms watchdog trips."""
    if cpus:
        os.sched_setaffinity(0, cpus)
    try:
        os.nice(nice - os.nice(0))
    except OSError:
        pass


def _stop(rig: subprocess.Popen, finish: float) -> int:
    """Let the run finish (up to ``finish`` s), else SIGTERM = Ctrl-C (rig stops safely and writes its
    summary); the whole process group if even that hangs."""
    try:
        out, err = rig.communicate(timeout=finish)
    except subprocess.TimeoutExpired:
        rig.send_signal(signal.SIGTERM)
        try:
            out, err = rig.communicate(timeout=180)     # rig's safe stop and its file's close
        except subprocess.TimeoutExpired:
            os.killpg(rig.pid, signal.SIGKILL)
            out, err = rig.communicate()
    for line in out.strip().splitlines():
        print("rig:", line, file=sys.stderr)
    if rig.returncode:
        print(f"rig run exited {rig.returncode} (the run did not complete): {err.strip()[-500:]}", file=sys.stderr)
    return rig.returncode


def set_parameter(page, name: str, value: str) -> None:
    """Type ``value`` into the Parameters panel's field for ``name`` and press its submit button,
    as a user does (the viewer sends the protocol's setParameters)."""
    row = page.locator("tr", has_text=name).first
    row.locator("textarea").fill(value)
    row.get_by_role("button", name="Submit change").click(timeout=30_000)
    page.keyboard.press("Escape")            # deselect the panel again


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
    ap.add_argument("--duration", type=float, default=30.0, help="s of control (real clock)")
    ap.add_argument("--at", type=float, default=25.0, help="screenshot this many s after rig starts")
    ap.add_argument("--settle", type=float, default=10.0, help="s to let the viewer load before rig starts")
    ap.add_argument("--tune-at", type=float, default=3.0,
                    help="s after rig starts: set trajectory.amplitude to 0.12 in the Parameters panel")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="passed to rig run")
    ap.add_argument("--rig-cpu", type=int, default=-1, help="pin rig (and its writer process) to this CPU (-1: do not)")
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
    httpd, http_port = serve(args.viewer, layout)
    rig, status = None, 1
    with tempfile.TemporaryDirectory() as tmp:
        failed = True
        try:
            ws_port = free_port()
            url = f"http://127.0.0.1:{http_port}/?ds=foxglove-websocket&ds.url=ws://127.0.0.1:{ws_port}"
            # this process: the browser and its driver inherit it; rig runs on the other CPUs at
            # nice -10 (a process can raise its niceness, but lowering it again needs CAP_SYS_NICE:
            # checked once rig runs)
            mine, my_nice = os.sched_getaffinity(0), os.nice(0)
            rig_cpus = {args.rig_cpu} if args.rig_cpu is not None else (mine - {args.browser_cpu} or mine)
            _place(None if args.browser_cpu is None else {args.browser_cpu}, 19)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=args.chromium, headless=True,
                                             args=["--no-sandbox", "--disable-dev-shm-usage"])
                page = browser.new_page(viewport={"width": width, "height": height})
                alerts: list[str] = []
                page.on("console", lambda m: alerts.append(m.text[:200]) if "Player alert" in m.text else None)
                page.goto(url)
                # Load the app first (seconds of JavaScript at full CPU), then start the run: the
                # viewer retries the connection until rig listens, and the run starts when it
                # subscribes to /live/state (--live-wait).
                page.wait_for_timeout(args.settle * 1000)
                page.get_by_role("button", name="Hide left sidebar").click(timeout=30_000)   # room for the panels
                rig = subprocess.Popen(
                    [sys.executable, "-m", "rig.cli", "run", "--quiet", "--clock", "real", "--duration",
                     str(args.duration), "--live", f"127.0.0.1:{ws_port}", "--live-tune", "--live-wait", "120",
                     "--out", str(Path(tmp) / "live.mcap"), *(a for kv in args.set for a in ("--set", kv))],
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp, start_new_session=True,
                    preexec_fn=functools.partial(_place, rig_cpus, -10))
                if os.getpriority(os.PRIO_PROCESS, rig.pid) > my_nice:
                    print(f"foxglove_screenshot: rig runs at nice {os.getpriority(os.PRIO_PROCESS, rig.pid)}, not "
                          f"{my_nice} (lowering niceness needs CAP_SYS_NICE): run as root, or --browser-cpu -1",
                          file=sys.stderr)
                t0 = time.monotonic()
                changes = [(args.tune_at, "trajectory.amplitude", "0.12")]
                while time.monotonic() - t0 < args.at:
                    if rig.poll() is not None:
                        page.wait_for_timeout(3000)      # the run ended early: let the panels draw what came
                        break
                    if changes and time.monotonic() - t0 >= changes[0][0]:
                        _, name, value = changes.pop(0)
                        set_parameter(page, name, value)
                    page.wait_for_timeout(250)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out))
                browser.close()
            failed = False
            for a in dict.fromkeys(a for a in alerts if "connection-failed" not in a):   # (before rig listened)
                print("viewer:", a, file=sys.stderr)
        finally:
            httpd.shutdown()
            if rig is not None:
                status = _stop(rig, finish=0.0 if failed else args.duration + 30.0)
    shrink_png(args.out, 500_000)
    print(f"{args.out}  {args.out.stat().st_size // 1000} kB  (viewer: {url})")
    return 0 if status == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
