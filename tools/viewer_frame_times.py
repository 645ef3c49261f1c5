#!/usr/bin/env python3
"""Frame times of the viewer's progressive levels, from a running server.

    tools/viewer_frame_times.py URL [--cameras 4] [--width 400]

Sends the first CAMERAS training cameras of `vknerf view` at URL one after
the other (each waits for its full frame, so nothing is cancelled), at
WIDTH pixels across (0: the training cameras' own), and prints each level's
render time as the server reports it (X-Render-Ms: the render and the PNG
encode) and the time from sending a camera to its full frame, as JSON
(means and the per-camera values). The standard library only.
"""

import argparse
import json
import statistics
import time
import urllib.request


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--cameras", type=int, default=4)
    ap.add_argument("--width", type=int, default=0)
    args = ap.parse_args()
    base = args.url.rstrip("/")
    with urllib.request.urlopen(base + "/api/scene") as r:
        scene = json.load(r)
    seq = 0
    levels = {}
    latency = []
    for cam in scene["cameras"][: args.cameras]:
        w = args.width or cam["width"]
        h = max(1, round(w * cam["height"] / cam["width"]))
        body = json.dumps({"c2w": cam["c2w"], "fov_y": cam["fov_y"], "width": w, "height": h})
        t0 = time.time()
        req = urllib.request.Request(base + "/api/camera", data=body.encode(), method="POST")
        with urllib.request.urlopen(req) as r:
            cid = json.load(r)["id"]
        while True:
            with urllib.request.urlopen(f"{base}/api/frame?after={seq}", timeout=600) as r:
                if r.status != 200:
                    continue
                r.read()
                seq = int(r.headers["X-Frame-Seq"])
                if int(r.headers["X-Camera-Id"]) != cid:
                    continue
                level = int(r.headers["X-Level"])
                size = f'{r.headers["X-Frame-Width"]}x{r.headers["X-Frame-Height"]}'
                levels.setdefault(level, {"size": size, "ms": []})["ms"].append(
                    float(r.headers["X-Render-Ms"]))
                if level == 1:
                    latency.append(1e3 * (time.time() - t0))
                    break
    out = {
        "levels": {
            ("full" if l == 1 else f"1/{l}"): {
                "size": v["size"],
                "mean_ms": round(statistics.mean(v["ms"]), 1),
                "ms": v["ms"],
            }
            for l, v in sorted(levels.items(), reverse=True)
        },
        "camera_to_full_frame_ms": {
            "mean": round(statistics.mean(latency), 1),
            "each": [round(x, 1) for x in latency],
        },
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
