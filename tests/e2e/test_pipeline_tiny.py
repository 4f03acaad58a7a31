"""End-to-end: the tiny simulated block (aerial oblique rig, MMS, backpack) through every stage
of a default job (validate, features, match, sfm, dense, fuse, mesh, export) with `citymesh run`, scored
against the simulator's truth.

The assertions are what the pipeline achieves today on this block, as regression guards; the
issues' goals (issue 4 and issue 5, "Must show") are printed as JSON next to them and are not
all met yet."""
import json
import os
import re
import shutil
import subprocess
import tempfile
import unittest

BIN = os.environ["CITYMESH_BIN_DIR"]
BLOCK = os.path.join(os.environ["CITYMESH_E2E_DIR"], "tiny7")


def score(poses, truth):
    out = subprocess.run([os.path.join(BIN, "citymesh-sfm-score"), "--poses", poses,
                          "--truth", truth], check=True, capture_output=True, text=True).stdout
    return json.loads(out)["platforms"]


class PipelineTinyTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.out = tempfile.mkdtemp(prefix="citymesh-e2e-pipeline-")
        run = subprocess.run([os.path.join(BIN, "citymesh"), "run", BLOCK, "--out", cls.out,
                              "--workers", "2"],
                             capture_output=True, text=True, timeout=1100)
        cls.log = run.stdout + run.stderr
        cls.returncode = run.returncode
        summary_path = os.path.join(cls.out, "sfm.json")
        cls.summary = None
        if os.path.exists(summary_path):
            with open(summary_path) as f:
                cls.summary = json.load(f)
        with open(os.path.join(BLOCK, "truth", "gsd.json")) as f:
            gsd = json.load(f)
        cls.aerial_gsd_m = gsd["aerial"]["nadir_gsd_m"]
        cls.dense_score = None
        origin = os.path.join(cls.out, "sfm", "origin.json")
        cloud, mesh = os.path.join(cls.out, "dense.ply"), os.path.join(cls.out, "mesh.ply")
        if all(os.path.exists(p) for p in (origin, cloud, mesh)):
            cls.dense_score = json.loads(subprocess.run(
                [os.path.join(BIN, "citymesh-dense-score"), "--block", BLOCK, "--origin", origin,
                 "--cloud", cloud, "--mesh", mesh],
                check=True, capture_output=True, text=True, timeout=600).stdout)

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.out, ignore_errors=True)

    def test_job_succeeds_with_the_colmap_model_cloud_and_mesh(self):
        self.assertEqual(self.returncode, 0, self.log[-4000:])
        for name in ("cameras.txt", "images.txt", "points3D.txt", "origin.json",
                     "image_sigma.json"):
            self.assertTrue(os.path.exists(os.path.join(self.out, "sfm", name)), name)
        for name in ("dense.ply", "fuse.json", "mesh.ply", "mesh_lod1.ply", "mesh.json",
                     "model.glb", "model.obj", "tiles/tileset.json", "export.json"):
            self.assertTrue(os.path.exists(os.path.join(self.out, name)), name)
        self.assertTrue(os.path.isdir(os.path.join(self.out, "depth")))

    def test_colmap_opens_the_model(self):
        if not os.path.exists("/usr/bin/colmap"):
            self.skipTest("colmap not installed (deploy/install-deps.sh installs it)")
        run = subprocess.run(["colmap", "model_analyzer", "--path", os.path.join(self.out, "sfm")],
                             capture_output=True, text=True, timeout=120)
        self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        found = re.search(r"Registered images:\s*(\d+)", run.stdout + run.stderr)
        self.assertIsNotNone(found, run.stdout + run.stderr)
        self.assertEqual(int(found.group(1)), sum(self.summary["registered_by_platform"].values()))

    def test_registration_and_reprojection(self):
        self.assertIsNotNone(self.summary, self.log[-4000:])
        for platform, count in self.summary["images_by_platform"].items():
            registered = self.summary["registered_by_platform"][platform]
            # Goal 99 %; the guard leaves room for run-to-run differences (2-thread Ceres).
            self.assertGreaterEqual(registered, 0.95 * count,
                                    (platform, self.summary["unregistered"]))
        self.assertLessEqual(self.summary["reprojection_rmse_px"], 0.8)

    def test_camera_centres_against_truth(self):
        self.assertIsNotNone(self.summary, self.log[-4000:])
        truth = os.path.join(BLOCK, "truth", "cameras.json")
        steps = {step: score(os.path.join(self.out, "sfm", "steps", f"{step}.json"), truth)
                 for step in ("terrestrial", "final")}
        initial = score(os.path.join(BLOCK, "block.json"), truth)
        final = steps["final"]
        goals = {p: {"center_rmse_m": final[p]["center_rmse_m"],
                     "center_goal_m": 0.5 * self.aerial_gsd_m,
                     "rotation_rmse_deg": final[p]["rotation_rmse_deg"], "rotation_goal_deg": 0.05,
                     "gnss_center_rmse_m": initial[p]["center_rmse_m"],
                     "terrestrial_only_center_rmse_m": steps["terrestrial"][p]["center_rmse_m"]}
                 for p in ("aerial", "mms", "backpack")}
        print(json.dumps({"sfm_tiny_vs_issue_goals": goals,
                          "check": self.summary["check"],
                          "registered_by_platform": self.summary["registered_by_platform"],
                          "terrestrial_images_with_15_aerial_ties":
                              self.summary["terrestrial_images_with_15_aerial_ties"]}))
        # Regression guards: the aerial block within one GSD, the MMS block (whose GNSS is
        # metres off) at least 4x closer to the truth than its GNSS.
        self.assertLessEqual(final["aerial"]["center_rmse_m"], self.aerial_gsd_m, final["aerial"])
        self.assertLessEqual(final["aerial"]["rotation_rmse_deg"], 0.05, final["aerial"])
        self.assertLessEqual(4 * final["mms"]["center_rmse_m"], initial["mms"]["center_rmse_m"],
                             (final["mms"], initial["mms"]))


    def test_glb_passes_the_khronos_validator(self):
        modules = os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "tools", "node_modules")
        if not os.path.isdir(os.path.join(modules, "gltf-validator")):
            self.skipTest("npm gltf-validator not installed (deploy/install-deps.sh installs it)")
        glb = os.path.join(self.out, "model.glb")
        self.assertTrue(os.path.exists(glb), self.log[-4000:])
        run = subprocess.run(["node", os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "worker",
                                                   "export", "validate_gltf.js"), modules, glb],
                             capture_output=True, text=True, timeout=120)
        self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        with open(os.path.join(self.out, "tiles", "tileset.json")) as f:
            tileset = json.load(f)
        self.assertEqual(tileset["asset"]["version"], "1.1")
        self.assertEqual(len(tileset["root"]["transform"]), 16)  # EPSG:2326 → ECEF placement

    def test_dense_cloud_and_mesh_against_truth(self):
        self.assertIsNotNone(self.dense_score, self.log[-4000:])
        cloud, mesh = self.dense_score["cloud"], self.dense_score["mesh"]
        with open(os.path.join(self.out, "fuse.json")) as f:
            fuse = json.load(f)
        goals = {
            "cloud_median_over_platform_gsd": {
                p: cloud["per_platform"][p]["median_over_gsd"] for p in ("aerial", "mms", "backpack")},
            "cloud_median_goal_over_gsd": 0.5,
            "lidar_within_5cm_of_cloud": {
                r: cloud["lidar_coverage"][r]["covered_fraction"] for r in ("alley", "facade")},
            "lidar_within_5cm_goal": 0.9,
            "lidar_to_mesh_mean_m": {
                r: mesh["lidar_to_mesh"][r]["mean_m"] for r in ("alley", "facade")},
            "lidar_to_mesh_goal_m": 0.05,
            "mesh_area_ratio": mesh["area_ratio"], "mesh_area_ratio_goal": 1.3,
            "fuse_removed": fuse["removed"],
        }
        print(json.dumps({"dense_tiny_vs_issue_goals": goals}))
        # Regression guards: every platform contributes points (backpack depth maps are still
        # nearly empty: side cameras close to the alley walls barely overlap), the aerial points
        # lie within one aerial GSD of the true surface (median), and the trimmed mesh adds no
        # bubble.
        for platform, least in (("aerial", 1000), ("mms", 1000), ("backpack", 20)):
            self.assertGreaterEqual(cloud["per_platform"][platform]["points"], least, platform)
        self.assertLessEqual(cloud["per_platform"]["aerial"]["median_over_gsd"], 1.0, cloud)
        self.assertGreater(mesh["faces"], 1000, mesh)
        self.assertLessEqual(mesh["area_ratio"], 1.3, mesh)

if __name__ == "__main__":
    unittest.main()
