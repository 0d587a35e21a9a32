#!/usr/bin/env python3
"""Generate the OpenCV reference fixtures used by tests/opencv_reference.rs.

OpenCV is an independent implementation of the lens models and of P3P; its values are checked
into tests/fixtures/opencv/ so that the Rust tests need no Python. Regenerate with

    pip install opencv-python-headless numpy
    python3 scripts/gen_opencv_fixtures.py

Conventions: OpenCV's camera frame (x right, y down, z forward) and pixel origin (centre of the
top-left pixel) are the project's. rvec/tvec map world to camera: X_cam = R(rvec) X_world + t.
OpenCV's fisheye model uses theta = atan(r / z), valid only in front of the camera, so the
fisheye fixtures stay below 80 degrees off axis.
"""
import json
import os

import cv2
import numpy as np

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "opencv")
rng = np.random.default_rng(20261213)


def random_dirs(n, max_deg):
    """Unit vectors with angle to +z uniform in [0, max_deg]."""
    th = np.radians(rng.uniform(0.0, max_deg, n))
    ph = rng.uniform(-np.pi, np.pi, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)


def kmat(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def fisheye_cases():
    lenses = [
        (250.0, 250.5, 399.5, 400.3, [0.02, -0.004, 0.001, -0.0002]),
        (760.0, 758.0, 1199.2, 1201.7, [-0.015, 0.003, -0.0009, 0.0001]),
        (300.0, 300.0, 640.0, 400.0, [0.0, 0.0, 0.0, 0.0]),
    ]
    cases = []
    for fx, fy, cx, cy, d in lenses:
        dirs = random_dirs(200, 79.0)
        ranges = rng.uniform(0.3, 6.0, (200, 1))
        world = dirs * ranges
        # Half the cases with a non-trivial pose.
        for with_pose in (False, True):
            if with_pose:
                rvec = rng.normal(0.0, 0.8, 3)
                tvec = rng.normal(0.0, 1.0, 3)
                R, _ = cv2.Rodrigues(rvec)
                # Place the points so that they are the same camera-frame points.
                pts = (R.T @ (world.T - tvec[:, None])).T
            else:
                rvec = np.zeros(3)
                tvec = np.zeros(3)
                pts = world
            img, _ = cv2.fisheye.projectPoints(
                pts.reshape(-1, 1, 3), rvec, tvec, kmat(fx, fy, cx, cy), np.array(d)
            )
            cases.append(
                {
                    "fx": fx, "fy": fy, "cx": cx, "cy": cy, "k": d,
                    "rvec": rvec.tolist(), "tvec": tvec.tolist(),
                    "points": pts.tolist(), "pixels": img.reshape(-1, 2).tolist(),
                }
            )
    return cases


def pinhole_cases():
    lenses = [
        (600.0, 601.0, 319.5, 239.5, [-0.12, 0.03, 0.0008, -0.0005, -0.002]),
        (1400.0, 1400.0, 960.0, 540.0, [0.08, -0.05, -0.001, 0.0012, 0.01]),
    ]
    cases = []
    for fx, fy, cx, cy, d in lenses:
        dirs = random_dirs(200, 35.0)
        ranges = rng.uniform(0.5, 8.0, (200, 1))
        world = dirs * ranges
        rvec = rng.normal(0.0, 0.8, 3)
        tvec = rng.normal(0.0, 1.0, 3)
        R, _ = cv2.Rodrigues(rvec)
        pts = (R.T @ (world.T - tvec[:, None])).T
        img, _ = cv2.projectPoints(pts, rvec, tvec, kmat(fx, fy, cx, cy), np.array(d))
        cases.append(
            {
                "fx": fx, "fy": fy, "cx": cx, "cy": cy, "dist": d,
                "rvec": rvec.tolist(), "tvec": tvec.tolist(),
                "points": pts.tolist(), "pixels": img.reshape(-1, 2).tolist(),
            }
        )
    return cases


def p3p_cases():
    K = kmat(800.0, 800.0, 640.0, 480.0)
    cases = []
    while len(cases) < 50:
        rvec = rng.normal(0.0, 1.0, 3)
        tvec = np.array([rng.normal(0, 0.5), rng.normal(0, 0.5), rng.uniform(3.0, 8.0)])
        R, _ = cv2.Rodrigues(rvec)
        cam = np.stack([rng.uniform(-1.5, 1.5, 3), rng.uniform(-1.0, 1.0, 3), np.zeros(3)], 1)
        cam[:, 2] = tvec[2] + rng.uniform(-1.0, 1.0, 3)
        cam[:, 0] += tvec[0]
        cam[:, 1] += tvec[1]
        world = (R.T @ (cam.T - tvec[:, None])).T
        img = (K @ (cam / cam[:, 2:3]).T).T[:, :2]
        n, rvecs, tvecs = cv2.solveP3P(
            world.reshape(3, 1, 3), img.reshape(3, 1, 2), K, None, flags=cv2.SOLVEPNP_P3P
        )
        if n == 0:
            continue
        sols = []
        for rv, tv in zip(rvecs, tvecs):
            sols.append({"rvec": np.asarray(rv).ravel().tolist(), "tvec": np.asarray(tv).ravel().tolist()})
        cases.append(
            {
                "K": K.tolist(), "points": world.tolist(), "pixels": img.tolist(),
                "true_rvec": rvec.tolist(), "true_tvec": tvec.tolist(), "solutions": sols,
            }
        )
    return cases


def main():
    os.makedirs(OUT, exist_ok=True)
    meta = {"generator": "scripts/gen_opencv_fixtures.py", "opencv": cv2.__version__,
            "numpy": np.__version__}
    for name, cases in (("fisheye_project", fisheye_cases()), ("pinhole_project", pinhole_cases()),
                        ("solve_p3p", p3p_cases())):
        with open(os.path.join(OUT, name + ".json"), "w") as f:
            json.dump({"meta": meta, "cases": cases}, f, indent=0)
            f.write("\n")
        print(name, len(cases), "cases")


if __name__ == "__main__":
    main()
