#!/usr/bin/env python3
"""Writes tests/fixtures/import/: calibration files as OpenCV and Kalibr write them, and the
pixels OpenCV projects through them, so that `calib::import` is checked against OpenCV itself.

* opencv_fisheye.yaml, opencv_pinhole.yaml: written by cv2.FileStorage (OpenCV's own writer).
* kalibr_camchain.yaml: Kalibr's camchain layout (cam0 pinhole-equidistant with the same
  lens as opencv_fisheye.yaml, cam1 ds). Kalibr is a ROS tool not installable here; the file
  follows its documented format (github.com/ethz-asl/kalibr/wiki/yaml-formats).
* projections.csv: model, x, y, z (camera frame), u, v: cv2.fisheye.projectPoints and
  cv2.projectPoints for the first two, and the Double Sphere projection of Usenko, Demmel and
  Cremers (3DV 2018, eq. 40-45) in numpy for cam1.

Run: python3 scripts/gen_import_fixtures.py   (numpy, opencv-python)
"""
import os

import cv2
import numpy as np

out = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "import")
os.makedirs(out, exist_ok=True)

W, H = 1280, 800
K = np.array([[412.31, 0.0, 641.7], [0.0, 411.95, 398.2], [0.0, 0.0, 1.0]])
D_fish = np.array([[0.0312], [-0.00871], [0.00224], [-0.000413]])
D_pin = np.array([[-0.281, 0.0731, 0.00092, -0.00041, -0.0078]])
DS = dict(xi=-0.181, alpha=0.589, fx=355.2, fy=354.7, cx=639.4, cy=401.1)

fs = cv2.FileStorage(os.path.join(out, "opencv_fisheye.yaml"), cv2.FILE_STORAGE_WRITE)
fs.write("image_width", W)
fs.write("image_height", H)
fs.write("camera_matrix", K)
fs.write("distortion_coefficients", D_fish)
fs.write("avg_reprojection_error", 0.0731)
fs.release()
fs = cv2.FileStorage(os.path.join(out, "opencv_pinhole.yaml"), cv2.FILE_STORAGE_WRITE)
fs.write("image_width", W)
fs.write("image_height", H)
fs.write("camera_matrix", K)
fs.write("distortion_coefficients", D_pin)
fs.release()

def fl(v):
    return ", ".join(repr(float(x)) for x in v)

with open(os.path.join(out, "kalibr_camchain.yaml"), "w") as f:
    f.write(f"""cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [{fl(D_fish.ravel())}]
  distortion_model: equidistant
  intrinsics: [{fl([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])}]
  resolution: [{W}, {H}]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9994397899015358, 0.01583231520610129, 0.029486338477008038, -0.1982100882850154]
  - [-0.014069141538300084, 0.9981545353408604, -0.05907269110882186, -0.003226884424352984]
  - [-0.03036717994712894, 0.05862475052124023, 0.9978181061738522, 0.0003909535695235701]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: ds
  distortion_coeffs: []
  distortion_model: none
  intrinsics: [{fl([DS['xi'], DS['alpha'], DS['fx'], DS['fy'], DS['cx'], DS['cy']])}]
  resolution: [{W}, {H}]
  rostopic: /cam1/image_raw
""")

rng = np.random.default_rng(7)
def directions(max_deg, n):
    th = np.radians(rng.uniform(0, max_deg, n))
    ph = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(0.5, 4.0, n)
    return np.stack([r * np.sin(th) * np.cos(ph), r * np.sin(th) * np.sin(ph), r * np.cos(th)], 1)

rows = []
p = directions(85, 40)
uv, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D_fish)
rows += [("opencv_fisheye",) + tuple(a) + tuple(b) for a, b in zip(p, uv.reshape(-1, 2))]
rows += [("kalibr_cam0",) + tuple(a) + tuple(b) for a, b in zip(p, uv.reshape(-1, 2))]
p = directions(40, 40)
uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D_pin)
rows += [("opencv_pinhole",) + tuple(a) + tuple(b) for a, b in zip(p, uv.reshape(-1, 2))]
p = directions(95, 40)
xi, al = DS["xi"], DS["alpha"]
for x, y, z in p:
    d1 = np.sqrt(x * x + y * y + z * z)
    zz = xi * d1 + z
    d2 = np.sqrt(x * x + y * y + zz * zz)
    den = al * d2 + (1 - al) * zz
    rows.append(("kalibr_cam1", x, y, z, DS["fx"] * x / den + DS["cx"], DS["fy"] * y / den + DS["cy"]))

with open(os.path.join(out, "projections.csv"), "w") as f:
    f.write(f"# cv2 {cv2.__version__}; numpy {np.__version__}; scripts/gen_import_fixtures.py\n")
    f.write("file,x,y,z,u,v\n")
    for r in rows:
        f.write(r[0] + "," + ",".join(f"{v:.12g}" for v in r[1:]) + "\n")
print("wrote", out)
