#!/usr/bin/env python3
"""Screenshot of a page in headless Chromium after it has run for a while.

Chromium's own --screenshot fires at the load event, before the viewer's
first frame arrives; this waits WAIT seconds first, through the DevTools
protocol (Page.captureScreenshot) over a plain WebSocket (the standard
library only, no packages).

    tools/viewer_screenshot.py URL OUT.png [--wait 20] [--size 1280x720]

docs/viewer.png came from `vknerf train ... --view` and this script
(docs/viewer.md says the exact commands).
"""

import argparse
import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request


def ws_connect(url):
    """A WebSocket client connection to ws://host:port/path."""
    assert url.startswith("ws://"), url
    host_port, path = url[5:].split("/", 1)
    host, port = host_port.split(":")
    s = socket.create_connection((host, int(port)), timeout=60)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /{path} HTTP/1.1\r\nHost: {host_port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    if b" 101 " not in head.split(b"\r\n")[0]:
        sys.exit(f"viewer_screenshot: WebSocket upgrade refused: {head!r}")
    return s


def ws_send(s, text):
    """One masked text frame."""
    data = text.encode()
    header = bytearray([0x81])
    n = len(data)
    if n < 126:
        header.append(0x80 | n)
    elif n < 1 << 16:
        header += bytes([0x80 | 126]) + struct.pack(">H", n)
    else:
        header += bytes([0x80 | 127]) + struct.pack(">Q", n)
    mask = os.urandom(4)
    s.sendall(bytes(header) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


def recv_exact(s, n):
    buf = b""
    while len(buf) < n:
        chunk = s.recv(n - len(buf))
        if not chunk:
            sys.exit("viewer_screenshot: the DevTools connection closed")
        buf += chunk
    return buf


def ws_recv(s):
    """One message (continuation frames joined)."""
    message = b""
    while True:
        b0, b1 = recv_exact(s, 2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", recv_exact(s, 2))[0]
        elif n == 127:
            n = struct.unpack(">Q", recv_exact(s, 8))[0]
        message += recv_exact(s, n)
        if b0 & 0x80:
            return message.decode()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("out")
    ap.add_argument("--wait", type=float, default=20.0)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--port", type=int, default=9333)
    args = ap.parse_args()
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if not browser:
        sys.exit("viewer_screenshot: no chromium on PATH; run tools/setup.sh")
    w, h = args.size.split("x")
    profile = tempfile.mkdtemp(prefix="vknerf-shot-")
    chrome = subprocess.Popen(
        [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
         f"--window-size={w},{h}", f"--remote-debugging-port={args.port}",
         f"--user-data-dir={profile}", args.url],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 30
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{args.port}/json") as r:
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
                if pages:
                    break
            except OSError:
                pass
            if time.time() > deadline:
                sys.exit("viewer_screenshot: Chromium's DevTools did not come up")
            time.sleep(0.5)
        time.sleep(args.wait)
        s = ws_connect(pages[0]["webSocketDebuggerUrl"])
        ws_send(s, json.dumps({"id": 1, "method": "Page.captureScreenshot",
                               "params": {"format": "png"}}))
        while True:
            reply = json.loads(ws_recv(s))
            if reply.get("id") == 1:
                break
        png = base64.b64decode(reply["result"]["data"])
        tmp = args.out + ".tmp"
        with open(tmp, "wb") as f:
            f.write(png)
        os.replace(tmp, args.out)
        print(f"wrote {args.out} ({len(png)} bytes)")
    finally:
        chrome.kill()
        chrome.wait()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main()
