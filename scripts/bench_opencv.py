#!/usr/bin/env python3
"""OpenCV references for benches/detect.rs, on the very frames the bench wrote.

    python3 scripts/bench_opencv.py THRESHOLD FRAME.pgm...

Prints one JSON object: per frame, the median time (ms) of
  seed:   cv2.threshold + cv2.findContours + cv2.moments per contour (the seed method's pipeline)
  ccl:    cv2.threshold + cv2.connectedComponentsWithStats
single-threaded (cv2.setNumThreads(1)). Needs opencv-python-headless and numpy.
"""
import json
import sys
import time

import cv2

cv2.setNumThreads(1)


def seed(img, t):
    _, th = cv2.threshold(img, t, 255, cv2.THRESH_BINARY)
    contours, _ = cv2.findContours(th, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        m = cv2.moments(c)
        if m["m00"] > 0:
            out.append((m["m10"] / m["m00"], m["m01"] / m["m00"]))
    return out


def ccl(img, t):
    _, th = cv2.threshold(img, t, 255, cv2.THRESH_BINARY)
    return cv2.connectedComponentsWithStats(th, connectivity=8)


def median_ms(fn, img, t, reps=15):
    # Calibrate a batch to ~20 ms.
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn(img, t)
        dt = time.perf_counter() - t0
        if dt > 0.02:
            break
        n *= 2
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            fn(img, t)
        times.append((time.perf_counter() - t0) / n)
    times.sort()
    return times[len(times) // 2] * 1e3


def main():
    t = int(sys.argv[1])
    res = {"opencv": cv2.__version__, "threads": cv2.getNumThreads(), "frames": {}}
    for path in sys.argv[2:]:
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SystemExit(f"{path}: cannot read")
        res["frames"][path] = {
            "seed_ms": median_ms(seed, img, t),
            "ccl_ms": median_ms(ccl, img, t),
            "seed_blobs": len(seed(img, t)),
        }
    print(json.dumps(res))


if __name__ == "__main__":
    main()
