"""deploy/k8s_manifests: the Kubernetes manifests of deploy/k8s are valid and fit together.

1. Every document validates against the Kubernetes OpenAPI schemas (npm kubernetes-models,
   offline) with no undeclared field (check_k8s_manifests.mjs).
2. Cross-references: selectors match pod labels, Services target container ports that exist,
   the StatefulSet's serviceName and the autoscaler's target and described object exist, the
   workers' CITYMESH_SERVER names the server Service and port, the flags in container args are
   flags of the real binaries (--help), the probe paths answer 200 on a real citymesh-server,
   and the autoscaler's metric is a gauge in that server's /metrics.
The cross-reference checker is also run on broken copies, which it must reject.
"""
import copy
import json
import os
import re
import subprocess
import sys
import unittest
import urllib.parse

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "integration"))
import harness  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
K8S = os.path.join(harness.SOURCE_DIR, "deploy", "k8s")


def load_manifests(directory=K8S):
    models = os.path.join(harness.SOURCE_DIR, "tools", "node_modules", "kubernetes-models")
    if not os.path.isdir(models):
        raise AssertionError(f"{models} missing: run deploy/install-deps.sh (npm ci in tools/)")
    proc = subprocess.run(["node", os.path.join(HERE, "check_k8s_manifests.mjs"), directory],
                          capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        raise AssertionError(f"schema check of {directory} failed:\n{proc.stderr}")
    return json.loads(proc.stdout)


def binary_flags(name):
    proc = subprocess.run([harness.binary(name), "--help"], capture_output=True, text=True,
                          timeout=30)
    return set(re.findall(r"(--[a-z][a-z0-9-]*)", proc.stdout))


def pod_templates(docs):
    for d in docs:
        if d["kind"] in ("Deployment", "StatefulSet"):
            yield d, d["spec"]["template"]


def cross_reference(docs, flags, server=None):
    """Problems found, as sentences naming the object and field."""
    problems = []
    by_kind = {}
    for d in docs:
        by_kind.setdefault(d["kind"], {})[d.get("metadata", {}).get("name", d["file"])] = d
    services = by_kind.get("Service", {})
    for d, template in pod_templates(docs):
        where = f"{d['kind']} {d['metadata']['name']}"
        labels = template.get("metadata", {}).get("labels", {})
        for k, v in d["spec"]["selector"].get("matchLabels", {}).items():
            if labels.get(k) != v:
                problems.append(f"{where}: selector {k}={v} does not match the pod labels")
        for c in template["spec"]["containers"]:
            ports = {p.get("name"): p["containerPort"] for p in c.get("ports", [])}
            program = c.get("command", [None])[0]
            if program not in flags:
                problems.append(f"{where}: container {c['name']} runs {program}, not a citymesh "
                                "binary")
            else:
                for arg in c.get("args", []):
                    flag = arg.split("=")[0]
                    if flag.startswith("--") and flag not in flags[program]:
                        problems.append(f"{where}: {program} has no flag {flag}")
            for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
                get = c.get(probe, {}).get("httpGet")
                if not get:
                    continue
                if isinstance(get["port"], str) and get["port"] not in ports:
                    problems.append(f"{where}: {probe} port {get['port']} is no container port")
                if server is not None:
                    status = server.get(get["path"], record=False).status
                    if status != 200:
                        problems.append(f"{where}: {probe} path {get['path']} answers {status}")
            for env in c.get("env", []):
                if env["name"] == "CITYMESH_SERVER":
                    url = urllib.parse.urlsplit(env["value"])
                    svc = services.get(url.hostname)
                    if svc is None:
                        problems.append(f"{where}: CITYMESH_SERVER host {url.hostname} is no "
                                        "Service")
                    elif url.port not in [p["port"] for p in svc["spec"]["ports"]]:
                        problems.append(f"{where}: CITYMESH_SERVER port {url.port} is not a port "
                                        f"of Service {url.hostname}")
        if d["kind"] == "StatefulSet" and d["spec"].get("serviceName") not in services:
            problems.append(f"{where}: serviceName {d['spec'].get('serviceName')} is no Service")
    for name, svc in services.items():
        selected = [t for d, t in pod_templates(docs)
                    if all(t.get("metadata", {}).get("labels", {}).get(k) == v
                           for k, v in svc["spec"]["selector"].items())]
        if not selected:
            problems.append(f"Service {name}: its selector matches no pod template")
        for p in svc["spec"]["ports"]:
            target = p.get("targetPort", p["port"])
            for t in selected:
                names = {cp.get("name") for c in t["spec"]["containers"] for cp in c.get("ports", [])}
                numbers = {cp["containerPort"] for c in t["spec"]["containers"]
                           for cp in c.get("ports", [])}
                if target not in names and target not in numbers:
                    problems.append(f"Service {name}: targetPort {target} is no container port")
    metrics_text = server.get("/metrics", record=False).body.decode() if server else None
    for name, hpa in by_kind.get("HorizontalPodAutoscaler", {}).items():
        ref = hpa["spec"]["scaleTargetRef"]
        if ref["name"] not in by_kind.get(ref["kind"], {}):
            problems.append(f"HorizontalPodAutoscaler {name}: target {ref['kind']} {ref['name']} "
                            "does not exist")
        for m in hpa["spec"].get("metrics", []):
            if m["type"] != "Object":
                continue
            described = m["object"]["describedObject"]
            if described["name"] not in by_kind.get(described["kind"], {}):
                problems.append(f"HorizontalPodAutoscaler {name}: described {described['kind']} "
                                f"{described['name']} does not exist")
            metric = m["object"]["metric"]["name"]
            adapters = [c for c in by_kind.get("ConfigMap", {}).values()
                        if metric in json.dumps(c.get("data", {}))]
            if not adapters:
                problems.append(f"HorizontalPodAutoscaler {name}: no prometheus-adapter rule "
                                f"exposes {metric}")
            if metrics_text is not None and f"# TYPE {metric} gauge" not in metrics_text:
                problems.append(f"HorizontalPodAutoscaler {name}: /metrics has no gauge {metric}")
    return problems


class K8sManifestsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.docs = load_manifests()
        cls.flags = {"citymesh-server": binary_flags("citymesh-server"),
                     "citymesh-worker": binary_flags("citymesh-worker")}

    def test_documents_present(self):
        kinds = sorted(d["kind"] for d in self.docs)
        self.assertEqual(kinds, ["ConfigMap", "Deployment", "HorizontalPodAutoscaler",
                                 "Kustomization", "Service", "StatefulSet"])
        (sts,) = [d for d in self.docs if d["kind"] == "StatefulSet"]
        self.assertEqual(sts["spec"]["replicas"], 1, "one server per data directory")
        mounts = sts["spec"]["template"]["spec"]["containers"][0]["volumeMounts"]
        claims = [c["metadata"]["name"] for c in sts["spec"]["volumeClaimTemplates"]]
        self.assertIn(mounts[0]["name"], claims, "the data directory is the persistent volume")
        (worker,) = [d for d in self.docs if d["kind"] == "Deployment"]
        resources = worker["spec"]["template"]["spec"]["containers"][0]["resources"]
        self.assertIn("memory", resources["limits"])
        self.assertIn("cpu", resources["requests"])

    def test_cross_references_against_a_real_server(self):
        server = harness.Server().start()
        try:
            client = harness.Client(server.url)
            self.assertEqual(cross_reference(self.docs, self.flags, client), [])
            client.close()
        finally:
            server.cleanup()

    def test_checker_rejects_broken_manifests(self):
        def broken(mutate):
            docs = copy.deepcopy(self.docs)
            mutate({d["kind"]: d for d in docs})
            return cross_reference(docs, self.flags)

        def selector(k):
            k["Service"]["spec"]["selector"]["app.kubernetes.io/component"] = "web"
        def target_port(k):
            k["Service"]["spec"]["ports"][0]["targetPort"] = "https"
        def server_url(k):
            k["Deployment"]["spec"]["template"]["spec"]["containers"][0]["env"][0]["value"] = \
                "http://citymesh:8080"
        def flag(k):
            k["Deployment"]["spec"]["template"]["spec"]["containers"][0]["args"].append("--slotz")
        def hpa_target(k):
            k["HorizontalPodAutoscaler"]["spec"]["scaleTargetRef"]["name"] = "citymesh-workers"
        def probe_port(k):
            k["StatefulSet"]["spec"]["template"]["spec"]["containers"][0]["readinessProbe"][
                "httpGet"]["port"] = "web"
        for mutate in (selector, target_port, server_url, flag, hpa_target, probe_port):
            self.assertNotEqual(broken(mutate), [], mutate.__name__)

    def test_checker_rejects_missing_metric_and_bad_probe_path(self):
        docs = copy.deepcopy(self.docs)
        for d in docs:
            if d["kind"] == "HorizontalPodAutoscaler":
                d["spec"]["metrics"][0]["object"]["metric"]["name"] = "citymesh_queue_lenght"
            if d["kind"] == "ConfigMap":
                d["data"]["config.yaml"] += "\n# citymesh_queue_lenght\n"
            if d["kind"] == "StatefulSet":
                d["spec"]["template"]["spec"]["containers"][0]["livenessProbe"]["httpGet"][
                    "path"] = "/healthz"
        server = harness.Server().start()
        client = harness.Client(server.url)
        try:
            problems = cross_reference(docs, self.flags, client)
        finally:
            client.close()
            server.cleanup()
        self.assertTrue(any("citymesh_queue_lenght" in p for p in problems), problems)
        self.assertTrue(any("/healthz" in p for p in problems), problems)

    def test_schema_check_rejects_unknown_and_mistyped_fields(self):
        import shutil
        import tempfile
        bad = tempfile.mkdtemp(prefix="citymesh-k8s-bad-")
        try:
            with open(os.path.join(K8S, "worker.yaml")) as f:
                text = f.read()
            for name, edit in (("typo", ("            limits:", "            limit:")),
                               ("type", ("  replicas: 1", "  replicas: one"))):
                with open(os.path.join(bad, "worker.yaml"), "w") as f:
                    f.write(text.replace(*edit))
                with self.assertRaises(AssertionError, msg=name) as caught:
                    load_manifests(bad)
                self.assertIn("worker.yaml", str(caught.exception))
        finally:
            shutil.rmtree(bad, ignore_errors=True)


if __name__ == "__main__":
    unittest.main()
