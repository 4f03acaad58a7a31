"""End-to-end: the tiny simulated block (aerial oblique rig, MMS, backpack) through every stage
of a default job (validate, features, match, sfm, dense, fuse, mesh, ..., export, evaluate) with
`citymesh run`, scored against the simulator's truth.

The assertions are what the pipeline achieves today on this block, as regression guards; the
issues' goals (issue 4 and issue 5, "Must show") are printed as JSON next to them and are not
all met yet."""
import json
import os
import re
import shutil
import subprocess
import tempfile
import sys
import time
import unittest

BIN = os.environ["CITYMESH_BIN_DIR"]
sys.path.insert(0, os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "tests", "integration"))
import harness  # noqa: E402  (real server and HTTP client of the cross-process tests)
BLOCK = os.path.join(os.environ["CITYMESH_E2E_DIR"], "tiny7")


def score(poses, truth):
    out = subprocess.run([os.path.join(BIN, "citymesh-sfm-score"), "--poses", poses,
                          "--truth", truth], check=True, capture_output=True, text=True).stdout
    return json.loads(out)["platforms"]


class PipelineTinyTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.out = tempfile.mkdtemp(prefix="citymesh-e2e-pipeline-")
        # The server's data folder is kept, so test_platform_comparison can run a second job
        # of the same dataset on it.
        cls.data = tempfile.mkdtemp(prefix="citymesh-e2e-data-")
        run = subprocess.run([os.path.join(BIN, "citymesh"), "run", BLOCK, "--out", cls.out,
                              "--workers", "2", "--keep-data", cls.data],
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

        cls.report = None
        if os.path.exists(os.path.join(cls.out, "report.json")):
            with open(os.path.join(cls.out, "report.json")) as f:
                cls.report = json.load(f)

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.out, ignore_errors=True)
        shutil.rmtree(cls.data, ignore_errors=True)

    def test_job_succeeds_with_the_colmap_model_cloud_and_mesh(self):
        self.assertEqual(self.returncode, 0, self.log[-4000:])
        for name in ("cameras.txt", "images.txt", "points3D.txt", "origin.json",
                     "image_sigma.json", "aerial_surface.ply"):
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
        # Regression guards: the aerial block within one GSD (0.016 m measured), the MMS block
        # (whose GNSS is 2.8 m off) within 0.1 m and 0.1° and at least 10x closer to the truth
        # than its GNSS (0.024 m / 0.066° measured with the rig extrinsics held to their
        # calibration at 2 mm / 0.01°), and the backpack (GNSS 3.7 m off, 1.5 m steps along the
        # alley since session 14) within 0.3 m (0.145 m measured; 1.8 m with the old 3 m steps).
        self.assertLessEqual(final["aerial"]["center_rmse_m"], self.aerial_gsd_m, final["aerial"])
        self.assertLessEqual(final["aerial"]["rotation_rmse_deg"], 0.05, final["aerial"])
        self.assertLessEqual(final["mms"]["center_rmse_m"], 0.1, final["mms"])
        self.assertLessEqual(final["mms"]["rotation_rmse_deg"], 0.1, final["mms"])
        self.assertLessEqual(10 * final["mms"]["center_rmse_m"], initial["mms"]["center_rmse_m"],
                             (final["mms"], initial["mms"]))
        self.assertLessEqual(final["backpack"]["center_rmse_m"], 0.3, final["backpack"])

    def test_cross_platform_links(self):
        self.assertIsNotNone(self.summary, self.log[-4000:])
        surface = self.summary["aerial_surface"]
        # Every aerial image of tiny has a neighbour from another station.
        self.assertEqual(surface["images"], self.summary["registered_by_platform"]["aerial"],
                         surface)
        self.assertGreater(surface["points"], 100000, surface)
        cross = self.summary["cross"]
        print(json.dumps({"cross_linked_images": cross["linked_images"],
                          "cross_links": cross["total_links"],
                          "cross_seconds": cross["seconds"],
                          "terrestrial_images_with_15_aerial_ties":
                              self.summary["terrestrial_images_with_15_aerial_ties"]}))
        # 13-15 images with 1,130-1,170 links kept measured since the guided matching is also
        # seeded with the tracked terrestrial keypoints (2-6 and 130-230 before); only the two
        # nadir images of tiny see the street (its obliques look 75-200 m away, past the MMS
        # road), so most MMS side cameras cannot be linked.
        self.assertGreaterEqual(cross["linked_images"], 6, cross["linked_images"])
        self.assertGreater(self.summary["cross_links"], 400, self.summary["cross_links"])

    def test_equalize_tables_from_the_links(self):
        # The colour pairs are the tie points that link the platforms; the held-out ΔE76 fell by
        # 68 % on tiny7b (12.9 → 4.1) where the projection-based pairs gave 5 %.
        self.assertEqual(self.returncode, 0, self.log[-4000:])
        with open(os.path.join(self.out, "equalize.json")) as f:
            equalize = json.load(f)
        print(json.dumps({k: equalize[k] for k in ("source_used", "link_points",
                                                   "evaluation_points", "delta_e76_before",
                                                   "delta_e76_after", "delta_e76_reduction")}))
        self.assertEqual(equalize["source_used"], "links", equalize)
        self.assertGreater(equalize["evaluation_points"], 100, equalize)
        self.assertGreater(equalize["delta_e76_reduction"], 0.55, equalize)

    def test_glb_passes_the_khronos_validator(self):
        modules = os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "tools", "node_modules")
        if not os.path.isdir(os.path.join(modules, "gltf-validator")):
            self.skipTest("npm gltf-validator not installed (deploy/install-deps.sh installs it)")
        glb = os.path.join(self.out, "model.glb")
        self.assertTrue(os.path.exists(glb), self.log[-4000:])
        # Every tile too (issue 6: "every glb and every tile"); 61 on a tiny7b job.
        tiles = sorted(os.path.join(root, name)
                       for root, _, names in os.walk(os.path.join(self.out, "tiles"))
                       for name in names if name.endswith(".glb"))
        self.assertGreater(len(tiles), 4, tiles)
        run = subprocess.run(["node", os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "worker",
                                                   "export", "validate_gltf.js"), modules, glb]
                             + tiles, capture_output=True, text=True, timeout=300)
        self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        reports = [json.loads(line) for line in run.stdout.splitlines() if line.strip()]
        self.assertEqual(len(reports), 1 + len(tiles), run.stdout[-2000:])
        for r in reports:
            self.assertEqual((r["errors"], r["warnings"]), (0, 0), r)
        with open(os.path.join(self.out, "tiles", "tileset.json")) as f:
            tileset = json.load(f)
        self.assertEqual(tileset["asset"]["version"], "1.1")
        self.assertEqual(len(tileset["root"]["transform"]), 16)  # EPSG:2326 → ECEF placement

    def test_glb_renders_in_three_js_in_headless_chromium(self):
        """What a portal does with model.glb (issue 6): three.js GLTFLoader + DRACOLoader in
        Debian's Chromium, offline, no console errors, a textured mesh, non-uniform pixels."""
        source = os.environ["CITYMESH_SOURCE_DIR"]
        modules = os.path.join(source, "tools", "node_modules")
        for needed in ("three", "playwright-core"):
            if not os.path.isdir(os.path.join(modules, needed)):
                self.fail(f"npm {needed} missing: run deploy/install-deps.sh")
        if not os.path.exists("/usr/bin/chromium"):
            self.fail("/usr/bin/chromium missing: run deploy/install-deps.sh")
        glb = os.path.join(self.out, "model.glb")
        self.assertTrue(os.path.exists(glb), self.log[-4000:])
        shot = os.path.join(self.out, "model_three_js.png")
        run = subprocess.run(["node", os.path.join(source, "tools", "view_glb.mjs"), modules, glb,
                              shot], capture_output=True, text=True, timeout=300)
        self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        seen = json.loads(run.stdout.strip().splitlines()[-1])
        self.assertTrue(seen["textured"], seen)
        self.assertGreater(seen["triangles"], 1000, seen)
        self.assertEqual(seen["console_errors"], [], seen)
        print(json.dumps({"three_js_view": seen}))

    def test_texture_stage_textures_the_glb(self):
        with open(os.path.join(self.out, "texture.json")) as f:
            texture = json.load(f)
        with open(os.path.join(self.out, "export.json")) as f:
            export = json.load(f)
        print(json.dumps({"texture_tiny": {
            "faces": texture["faces"], "faces_textured": texture["faces_textured"],
            "atlases": texture["atlases"], "seconds": texture["seconds"],
            "draco_ratio_without_textures": export["glb"]["compression_ratio"],
            "glb_texture_bytes": export["glb"]["texture_bytes"]}}))
        for name in ("mesh.obj", "mesh.mtl", "mesh_atlas0.jpg", "mesh_lod1.obj"):
            self.assertTrue(os.path.exists(os.path.join(self.out, "texture", name)), name)
        self.assertTrue(export["textured"], export)
        self.assertFalse(export["colored"], export)  # texture replaces the vertex colours
        # Regression guards: on tiny7, 99.6 % of the faces have a view; the rest a flat colour.
        self.assertGreaterEqual(texture["faces_textured"], 0.95 * texture["faces"], texture)
        self.assertLess(texture["seconds"], 30, texture)
        self.assertLessEqual(export["glb"]["compression_ratio"], 0.2, export["glb"])
        self.assertGreater(export["glb"]["texture_bytes"], 0, export["glb"])
        # The glb's JSON chunk: a base-colour texture with an embedded JPEG.
        with open(os.path.join(self.out, "model.glb"), "rb") as f:
            data = f.read()
        length = int.from_bytes(data[12:16], "little")
        gltf = json.loads(data[20:20 + length])
        self.assertEqual(gltf["images"][0]["mimeType"], "image/jpeg")
        self.assertIn("baseColorTexture", gltf["materials"][0]["pbrMetallicRoughness"])

    def test_textured_model_looks_like_the_photos(self):
        """model.obj and the grey mesh.ply rendered from the true poses of four MMS side images
        (citymesh-simulate render, textures as captured) and compared with the photos
        (citymesh-texture-score: luminance SSIM at 1/4 resolution where the mesh is right).
        The images are in the job, so this guards the texture's mapping (UVs, atlases, views,
        levelling); fidelity on withheld images is tests/bench/bench_texture.sh."""
        with open(os.path.join(BLOCK, "truth", "cameras.json")) as f:
            truth = json.load(f)
        with open(os.path.join(self.out, "sfm", "origin.json")) as f:
            origin = json.load(f)["origin"]
        wanted = {"images/mms/0003_left.jpg", "images/mms/0003_right.jpg",
                  "images/mms/0005_left.jpg", "images/mms/0005_right.jpg"}
        images = [dict(im) for im in truth["images"] if im["file"] in wanted]
        self.assertEqual(len(images), 4)
        for im in images:
            im["center"] = [im["center"][k] - origin[k] for k in range(3)]
        work = tempfile.mkdtemp(prefix="citymesh-e2e-texture-")
        try:
            cams = os.path.join(work, "cams.json")
            with open(cams, "w") as f:
                json.dump({"sensors": truth["sensors"], "images": images}, f)
            scores = {}
            for kind, mesh in (("textured", "model.obj"), ("grey", "mesh.ply")):
                subprocess.run([os.path.join(BIN, "citymesh-simulate"), "render", "--mesh",
                                os.path.join(self.out, mesh), "--cameras", cams, "--out",
                                os.path.join(work, kind)], check=True, capture_output=True,
                               timeout=300)
                scores[kind] = json.loads(subprocess.run(
                    [os.path.join(BIN, "citymesh-texture-score"), "--block", BLOCK,
                     "--cameras", cams, "--rendered", os.path.join(work, kind),
                     "--coverage-mesh", os.path.join(self.out, "mesh.ply"),
                     "--truth-mesh", os.path.join(BLOCK, "truth", "mesh.ply"),
                     "--origin", os.path.join(self.out, "sfm", "origin.json"),
                     "--reduce", "4", "--min-covered", "0.02"],
                    check=True, capture_output=True, text=True, timeout=300).stdout)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        print(json.dumps({"texture_fidelity_in_job_views": {
            k: {"median": v["ssim_median"], "scored": v["scored_images"]}
            for k, v in scores.items()}}))
        # Regression guards: tiny7b in session 16 gave about 0.85-0.9 textured, 0.0-0.07 grey
        # (withheld views); a texture pasted from the wrong views scores about 0.08.
        self.assertGreaterEqual(scores["textured"]["scored_images"], 2, scores)
        self.assertGreater(scores["textured"]["ssim_median"], 0.6, scores)
        self.assertGreater(scores["textured"]["ssim_median"],
                           scores["grey"]["ssim_median"] + 0.3, scores)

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

    def test_evaluate_stage_report(self):
        """The evaluate stage's report.json (issue 8): valid against its schema, and its figures
        are the ones the scoring tools above compute independently from the same files."""
        self.assertIsNotNone(self.report, self.log[-4000:])
        for name in ("report.html", "cmd.ply", "cmd.glb", "evaluate.json"):
            self.assertTrue(os.path.exists(os.path.join(self.out, name)), name)
        modules = os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "tools", "node_modules")
        ajv = os.path.join(modules, ".bin", "ajv")
        if os.path.exists(ajv):
            schema = os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "api", "schemas",
                                  "report.schema.json")
            run = subprocess.run([ajv, "validate", "--spec=draft7", "--all-errors", "-s", schema,
                                  "-d", os.path.join(self.out, "report.json")],
                                 capture_output=True, text=True, timeout=120)
            self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
        # Cloud-to-mesh per region: the same distances as citymesh-dense-score's.
        self.assertIsNotNone(self.dense_score, self.log[-4000:])
        regions = {r["name"]: r["cmd"] for r in self.report["mesh"]["regions"]}
        for name, score in self.dense_score["mesh"]["lidar_to_mesh"].items():
            self.assertEqual(regions[name]["count"], score["count"], name)
            self.assertAlmostEqual(regions[name]["mean_m"], score["mean_m"], places=9, msg=name)
            self.assertAlmostEqual(regions[name]["p90_m"], score["p90_m"], places=9, msg=name)
        # SfM figures: sfm.json's. The server uploads only the files block.json names, so the
        # job's evaluate task has no truth/; `citymesh run` re-scores the fetched result against
        # the block's truth/ with the same code (citymesh evaluate --truth).
        sfm = self.report["sfm"]
        for platform, count in self.summary["registered_by_platform"].items():
            self.assertEqual(sfm["images"][platform]["registered"], count, platform)
        self.assertAlmostEqual(sfm["reprojection_rmse_px"], self.summary["reprojection_rmse_px"])
        self.assertAlmostEqual(sfm["check_points"]["rmse_m"], self.summary["check"]["rmse_3d_m"])
        for platform in ("aerial", "mms", "backpack"):
            self.assertGreater(sfm["truth"][platform]["images"], 0, platform)
        self.assertIn("truth", self.report["mesh"])
        # Time and peak memory of the stages whose summaries the evaluate task receives.
        stages = {s["name"]: s for s in self.report["stages"]}
        for name in ("sfm", "fuse", "mesh", "evaluate"):
            self.assertIn(name, stages)
            self.assertGreater(stages[name]["seconds"], 0, name)
            self.assertGreater(stages[name]["peak_rss_mb"], 1, name)
        print(json.dumps({"report_tiny": {
            "cmd_mean_m": {n: r["mean_m"] for n, r in regions.items()},
            "stages": {n: [round(s["seconds"], 1), round(s["peak_rss_mb"])]
                       for n, s in stages.items()}}}))

    def test_citymesh_evaluate_rescores_with_every_stage(self):
        """`citymesh evaluate` (issue 8 item 4) on the fetched result: the same distances as the
        stage, and every stage's time from the summaries in the folder."""
        self.assertIsNotNone(self.report, self.log[-4000:])
        rescored = tempfile.mkdtemp(prefix="citymesh-e2e-evaluate-")
        try:
            shutil.copytree(os.path.join(self.out, "sfm"), os.path.join(rescored, "sfm"))
            for name in os.listdir(self.out):
                if name.endswith(".json") or name in ("mesh.ply", "dense.ply"):
                    shutil.copy(os.path.join(self.out, name), rescored)
            run = subprocess.run([os.path.join(BIN, "citymesh"), "evaluate", rescored, "--truth",
                                  os.path.join(BLOCK, "truth")],
                                 capture_output=True, text=True, timeout=300)
            self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
            with open(os.path.join(rescored, "report.json")) as f:
                report = json.load(f)
            self.assertEqual(report["mesh"]["regions"], self.report["mesh"]["regions"])
            # Pose error against the truth: citymesh-sfm-score's figures on the same poses.
            final = score(os.path.join(self.out, "sfm", "steps", "final.json"),
                          os.path.join(BLOCK, "truth", "cameras.json"))
            for platform in ("aerial", "mms", "backpack"):
                truth = report["sfm"]["truth"][platform]
                self.assertAlmostEqual(truth["center_rmse_m"], final[platform]["center_rmse_m"],
                                       places=9)
                self.assertAlmostEqual(truth["rotation_rmse_deg"],
                                       final[platform]["rotation_rmse_deg"], places=9)
            self.assertAlmostEqual(report["mesh"]["truth"]["area_ratio"],
                                   self.dense_score["mesh"]["area_ratio"], places=9)
            names = [s["name"] for s in report["stages"]]
            for name in ("validate", "features", "match", "sfm", "dense", "fuse", "mesh",
                         "export", "evaluate"):
                self.assertIn(name, names)
            self.assertIn("alley", run.stdout)
        finally:
            shutil.rmtree(rescored, ignore_errors=True)


    def test_platform_comparison(self):
        """Issue 8 item 3: a second job of the same dataset with the job option platforms
        ["aerial"] on the same server (features reused), then POST /v1/comparisons through
        `citymesh compare`: the table region × platform combination holds each job's own
        report figures, and the aerial job saw only aerial images."""
        self.assertEqual(self.returncode, 0, self.log[-4000:])
        server = harness.Server(data_dir=self.data, local_workers=2)
        compared = tempfile.mkdtemp(prefix="citymesh-e2e-compare-")
        try:
            server.start()
            token = server.token("local")
            client = harness.Client(server.url, token)
            jobs = client.get("/jobs", record=False).json()["jobs"]
            self.assertEqual(len(jobs), 1, jobs)
            full = jobs[0]
            submitted = client.post("/processes/reconstruct/execution",
                                    {"dataset": full["dataset"],
                                     "options": {"platforms": ["aerial"]}}, record=False)
            self.assertEqual(submitted.status, 201, submitted.body)
            aerial = submitted.json()["jobID"]
            deadline = time.time() + 900
            status = {}
            while time.time() < deadline:
                status = client.get(f"/jobs/{aerial}", record=False).json()
                if status["status"] in ("successful", "failed", "dismissed"):
                    break
                time.sleep(2)
            self.assertEqual(status["status"], "successful", json.dumps(status)[:3000] + server.log())
            stages = {st["name"]: st for st in status["stages"]}
            self.assertIn("reused", stages["features"].get("message", ""), stages["features"])

            report = client.get(f"/jobs/{aerial}/artifacts/report.json", record=False).json()
            self.assertEqual(report["platforms"], ["aerial"])
            self.assertEqual(set(report["sfm"]["images"]), {"aerial"}, report["sfm"]["images"])
            self.assertEqual(report["sfm"]["images"]["aerial"]["total"], 20)

            env = dict(os.environ, CITYMESH_SERVER=server.url, CITYMESH_TOKEN=token)
            run = subprocess.run([os.path.join(BIN, "citymesh"), "compare", aerial,
                                  full["jobID"], "--out", compared],
                                 capture_output=True, text=True, timeout=120, env=env)
            self.assertEqual(run.returncode, 0, run.stdout + run.stderr)
            self.assertIn("aerial + mms + backpack", run.stdout)
            with open(os.path.join(compared, "comparison.json")) as f:
                comparison = json.load(f)
            modules = os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "tools", "node_modules")
            ajv = os.path.join(modules, ".bin", "ajv")
            if os.path.exists(ajv):
                schema = os.path.join(os.environ["CITYMESH_SOURCE_DIR"], "api", "schemas",
                                      "comparison.schema.json")
                check = subprocess.run([ajv, "validate", "--spec=draft7", "--all-errors", "-s",
                                        schema, "-d", os.path.join(compared, "comparison.json")],
                                       capture_output=True, text=True, timeout=120)
                self.assertEqual(check.returncode, 0, check.stdout + check.stderr)
            self.assertEqual([c["label"] for c in comparison["columns"]],
                             ["aerial", "aerial + mms + backpack"])
            full_regions = {r["name"]: r["cmd"] for r in self.report["mesh"]["regions"]}
            aerial_regions = {r["name"]: r["cmd"] for r in report["mesh"]["regions"]}
            for row in comparison["regions"]:
                name = row["name"]
                self.assertAlmostEqual(row["cells"][1]["mean_m"], full_regions[name]["mean_m"],
                                       places=9, msg=name)
                self.assertAlmostEqual(row["cells"][0]["mean_m"], aerial_regions[name]["mean_m"],
                                       places=9, msg=name)
            with open(os.path.join(compared, "comparison.html")) as f:
                html = f.read()
            self.assertIn("<svg", html)
            stored = client.get(f"/v1/comparisons/{comparison['id']}", record=False).json()
            self.assertEqual(stored, comparison)
            print(json.dumps({"platform_comparison_tiny": {
                row["name"]: {"means_m": [c["mean_m"] if c else None for c in row["cells"]],
                              "trend": row["trend"]}
                for row in comparison["regions"] + [comparison["overall"]]}}))
        finally:
            server.cleanup()
            shutil.rmtree(compared, ignore_errors=True)


if __name__ == "__main__":
    unittest.main()
