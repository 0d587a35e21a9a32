#!/usr/bin/env python3
"""Calibrate the same chessboard images with OpenCV, for comparison (BENCHMARKS.md).

    pip install opencv-python-headless numpy
    python3 scripts/opencv_fisheye_calibrate.py COLS ROWS SQUARE_M IMAGE...

Corners by cv2.findChessboardCornersSB, model cv2.fisheye (Kannala-Brandt k1..k4, valid below
90 degrees off axis). Prints one JSON object: K, D, RMS and the number of boards found.
"""
import json
import sys

import cv2
import numpy as np


def main():
    cols, rows, square = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    obj = np.zeros((1, cols * rows, 3), np.float64)
    obj[0, :, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    objpoints, imgpoints, size = [], [], None
    for path in sys.argv[4:]:
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        size = img.shape[::-1]
        ok, corners = cv2.findChessboardCornersSB(img, (cols, rows), cv2.CALIB_CB_ACCURACY)
        if ok:
            objpoints.append(obj)
            imgpoints.append(corners.reshape(1, -1, 2).astype(np.float64))
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    guess = False
    try:
        K, D = np.zeros((3, 3)), np.zeros((4, 1))
        rms, K, D, _, _ = cv2.fisheye.calibrate(objpoints, imgpoints, size, K, D, flags=flags, criteria=crit)
    except cv2.error:
        # OpenCV's own initialisation fails on wide views: give it an equidistant guess (a
        # 180-degree circle filling the shorter side), which our calibration does not need.
        guess = True
        f = min(size) / 2 / (np.pi / 2)
        K = np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1.0]])
        D = np.zeros((4, 1))
        rms, K, D, _, _ = cv2.fisheye.calibrate(objpoints, imgpoints, size, K, D,
                                                flags=flags | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS, criteria=crit)
    print(json.dumps({"opencv": cv2.__version__, "boards": len(objpoints), "images": len(sys.argv) - 4,
                      "needed_initial_guess": guess,
                      "rms_px": rms, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
                      "k": D.ravel().tolist()}))


if __name__ == "__main__":
    main()
