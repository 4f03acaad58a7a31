"""End-to-end: the tiny simulated block (aerial oblique rig, MMS, backpack) through validate,
features, match and sfm with `citymesh run`, scored against the simulator's truth.

The assertions are what the pipeline achieves today on this block, as regression guards; the
issue's goals (issue 4, "Must show": centres ≤ 0.5 aerial GSD on every platform, rotations
≤ 0.05°, check points ≤ 1 GSD, 95 % of terrestrial images tied to aerial ones) are printed as
JSON next to them and are not all met yet."""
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


class SfmTinyTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.out = tempfile.mkdtemp(prefix="citymesh-e2e-sfm-")
        run = subprocess.run([os.path.join(BIN, "citymesh"), "run", BLOCK, "--out", cls.out,
                              "--stages", "validate,features,match,sfm"],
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

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.out, ignore_errors=True)

    def test_job_succeeds_with_the_colmap_model(self):
        self.assertEqual(self.returncode, 0, self.log[-4000:])
        for name in ("cameras.txt", "images.txt", "points3D.txt", "origin.json",
                     "image_sigma.json"):
            self.assertTrue(os.path.exists(os.path.join(self.out, "sfm", name)), name)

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


if __name__ == "__main__":
    unittest.main()
