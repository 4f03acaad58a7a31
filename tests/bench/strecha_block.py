#!/usr/bin/env python3
"""Turns a Strecha scene (../shared/data/strecha/<scene>) into a citymesh block for the SfM bench.

The calibrated K becomes the sensor's interior orientation; the true poses, perturbed by GNSS-like
noise (default σ 0.5 m per axis, 2° per axis), become the initial exterior orientation; the true
poses go to truth/cameras.json in the simulator's format, so one scorer reads both.

Strecha camera files hold K, R (camera axes → world, as block.json's world_from_cam) and the
centre C; their K puts pixel centres at integer coordinates, block.json at +0.5 (DESIGN.md §4).

Usage: strecha_block.py SCENE_DIR OUT_DIR [--seed N] [--sigma-m 0.5] [--sigma-deg 2]
"""
import argparse
import json
import math
import os
import random
import shutil
import sys


def read_camera(path):
    rows = [list(map(float, line.split())) for line in open(path) if line.strip()]
    if len(rows) != 9:
        sys.exit(f"{path}: expected 9 rows (K, distortion, R, C, size), found {len(rows)}")
    k, rotation, center, size = rows[0:3], rows[4:7], rows[7], rows[8]
    return k, rotation, center, (int(size[0]), int(size[1]))


def rotation_from_vector(w):
    """Rodrigues: rotation matrix of the rotation vector w (radians)."""
    angle = math.sqrt(sum(x * x for x in w))
    if angle < 1e-15:
        return [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    x, y, z = (c / angle for c in w)
    c, s, t = math.cos(angle), math.sin(angle), 1 - math.cos(angle)
    return [[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c]]


def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scene")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sigma-m", type=float, default=0.5)
    parser.add_argument("--sigma-deg", type=float, default=2.0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    cameras_dir = os.path.join(args.scene, "gt_dense_cameras")
    images_dir = os.path.join(args.scene, "images")
    if not os.path.isdir(cameras_dir) or not os.path.isdir(images_dir):
        sys.exit(f"{args.scene}: needs gt_dense_cameras/ and images/")
    names = sorted(n for n in os.listdir(images_dir) if n.lower().endswith((".jpg", ".png")))
    if len(names) < 2:
        sys.exit(f"{images_dir}: fewer than two images")

    os.makedirs(os.path.join(args.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(args.out, "truth"), exist_ok=True)
    sensor = None
    images, truth_images = [], []
    sigma_rad = math.radians(args.sigma_deg)
    for name in names:
        k, rotation, center, (width, height) = read_camera(os.path.join(cameras_dir, name + ".camera"))
        if sensor is None:
            # One sensor: Strecha's images share the calibration (checked below).
            sensor = {"id": "strecha", "platform": "backpack", "rig": "", "width": width,
                      "height": height, "fx": k[0][0], "fy": k[1][1], "cx": k[0][2] + 0.5,
                      "cy": k[1][2] + 0.5, "k1": 0.0, "k2": 0.0, "k3": 0.0, "p1": 0.0, "p2": 0.0,
                      "mask": None}
        elif abs(sensor["fx"] - k[0][0]) > 1e-6 or sensor["width"] != width:
            sys.exit(f"{name}: calibration differs from the first image's")
        shutil.copyfile(os.path.join(images_dir, name), os.path.join(args.out, "images", name))
        noisy_center = [c + rng.gauss(0, args.sigma_m) for c in center]
        noise = rotation_from_vector([rng.gauss(0, sigma_rad) for _ in range(3)])
        noisy_rotation = matmul(rotation, noise)
        common = {"file": f"images/{name}", "sensor": "strecha", "mask": None}
        images.append({**common, "center": noisy_center,
                       "center_sigma_m": [args.sigma_m] * 3, "world_from_cam": noisy_rotation,
                       "rotation_sigma_deg": args.sigma_deg})
        truth_images.append({**common, "center": center, "center_sigma_m": [0.001] * 3,
                             "world_from_cam": rotation, "rotation_sigma_deg": 0.001})
    scene = os.path.basename(os.path.normpath(args.scene))
    block = {"format": "citymesh-block/1", "name": scene, "crs": "LOCAL", "sensors": [sensor],
             "images": images, "gcps": []}
    truth = {"format": "citymesh-truth-cameras/1", "crs": "LOCAL", "sensors": [sensor],
             "images": truth_images}
    with open(os.path.join(args.out, "block.json"), "w") as f:
        json.dump(block, f, indent=1)
    with open(os.path.join(args.out, "truth", "cameras.json"), "w") as f:
        json.dump(truth, f, indent=1)
    print(json.dumps({"scene": scene, "images": len(images), "out": args.out}))


if __name__ == "__main__":
    main()
