#!/usr/bin/env python3
"""PX4's yaw in flight from its own ULog, read with pyulog: the independent reference for the
harness's `external/px4_log.rs` (the acceptance test compares the two on each PX4 6-DoF flight).

In flight is where `vehicle_land_detected.landed` is false. Our samples are
`vehicle_visual_odometry` at its `timestamp_sample` (where PX4 placed them in its clock), PX4's
estimate `vehicle_attitude`, the truth `vehicle_attitude_groundtruth`. The placement is the
shift s (a 0.5 ms grid over +-150 ms, then a parabola through the best point and its
neighbours) minimising the mean square of our samples' yaw against the truth at t - s.

Usage: px4_log_yaw.py LOG.ulg  -> one JSON line:
{"placement_ms", "ours_at_placement_rms_deg", "px4_raw_rms_deg", "px4_at_placement_rms_deg"}
"""
import json
import sys

import numpy as np
from pyulog import ULog


def yaw(d):
    w, x, y, z = (d[f"q[{i}]"].astype(float) for i in range(4))
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def main(path):
    topics = ["vehicle_attitude", "vehicle_attitude_groundtruth",
              "vehicle_visual_odometry", "vehicle_land_detected"]
    log = ULog(path, topics)
    d = {m.name: m.data for m in log.data_list if m.multi_id == 0}
    land = d["vehicle_land_detected"]

    def airborne(t):
        i = np.searchsorted(land["timestamp"], t, side="right") - 1
        return (i >= 0) & (land["landed"][np.clip(i, 0, None)] == 0)

    g = d["vehicle_attitude_groundtruth"]
    order = np.argsort(g["timestamp"], kind="stable")
    tg = g["timestamp"][order].astype(float)
    yg = np.unwrap(yaw(g)[order])
    a = d["vehicle_attitude"]
    ta, ya = a["timestamp"].astype(float), yaw(a)
    keep = airborne(a["timestamp"])
    ta, ya = ta[keep], ya[keep]
    v = d["vehicle_visual_odometry"]
    tv, yv = v["timestamp_sample"].astype(float), yaw(v)
    keep = airborne(v["timestamp_sample"])
    tv, yv = tv[keep], yv[keep]

    def errors(t, y, shift):
        ts = t - shift
        inside = (ts >= tg[0]) & (ts < tg[-1])
        e = y[inside] - np.interp(ts[inside], tg, yg)
        return np.angle(np.exp(1j * e))

    def cost(s):
        e = errors(tv, yv, s)
        return np.mean(e * e) if len(e) else np.inf

    step = 500.0
    n = 300
    costs = [cost(k * step) for k in range(-n, n + 1)]
    k = int(np.argmin(costs)) - n
    s0 = k * step
    if abs(k) < n:
        cm, c0, cp = cost(s0 - step), cost(s0), cost(s0 + step)
        curv = cm - 2 * c0 + cp
        if curv > 0:
            s0 += 0.5 * step * (cm - cp) / curv

    def rms_deg(e):
        return float(np.degrees(np.sqrt(np.mean(e * e))))

    print(json.dumps({
        "placement_ms": s0 / 1e3,
        "ours_at_placement_rms_deg": rms_deg(errors(tv, yv, s0)),
        "px4_raw_rms_deg": rms_deg(errors(ta, ya, 0.0)),
        "px4_at_placement_rms_deg": rms_deg(errors(ta, ya, s0)),
    }))


if __name__ == "__main__":
    main(sys.argv[1])
