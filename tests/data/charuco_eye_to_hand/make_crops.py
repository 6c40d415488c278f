"""Crop the ChArUco recording for CI and check the crops detect as the originals.

python tests/data/charuco_eye_to_hand/make_crops.py PATH/TO/test_set_charuco
"""

import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

SRC = Path(sys.argv[1])
DST = Path(__file__).resolve().parent
(DST / "crops").mkdir(parents=True, exist_ok=True)
dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
board = cv2.aruco.CharucoBoard((5, 7), 0.036195, 0.018256, dic)
det = cv2.aruco.CharucoDetector(board)
crops = {}
total = 0
for i in range(16):
    img = cv2.imread(str(SRC / f"images/{i}.png"), cv2.IMREAD_GRAYSCALE)
    cc, ci, mc, mi = det.detectBoard(img)
    pts = np.concatenate([c.reshape(-1, 2) for c in mc])
    lo = np.maximum(np.floor(pts.min(0)) - 80, 0).astype(int)
    hi = np.minimum(np.ceil(pts.max(0)) + 80, [img.shape[1], img.shape[0]]).astype(int)
    crop = img[lo[1] : hi[1], lo[0] : hi[0]]
    f = DST / "crops" / f"{i}.png"
    cv2.imwrite(str(f), crop, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    total += f.stat().st_size
    # Check: the crop pasted back on a flat canvas detects the same corners.
    canvas = np.full_like(img, int(np.median(crop)))
    canvas[lo[1] : hi[1], lo[0] : hi[0]] = crop
    cc2, ci2, _, _ = det.detectBoard(canvas)
    same = (ci is None and ci2 is None) or (
        ci is not None and ci2 is not None and np.array_equal(ci, ci2)
    )
    d = 0 if not same or ci is None else np.abs(cc - cc2).max()
    assert same and d == 0, f"crop {i} does not detect as the original"
    crops[i] = {"x": int(lo[0]), "y": int(lo[1]), "fill": int(np.median(crop))}
    print(i, crop.shape, f.stat().st_size // 1024, "KB", "same:", same, d)
print("total MB", total / 1e6)
yaml.safe_dump({"image_size": [1600, 1200], "crops": crops}, open(DST / "crops.yaml", "w"))
for i in range(16):
    (DST / "poses").mkdir(exist_ok=True)
    shutil.copy(SRC / f"poses/{i}.yaml", DST / "poses" / f"{i}.yaml")
shutil.copy(SRC / "cal_data.yaml", DST / "cal_data.yaml")
