"""deploy/kubernetes/: every manifest validates against a pinned Kubernetes version's
schemas (kubernetes-validate ships them, so this runs offline), and the manifests fit
together: the autoscaler scales the Deployment on CPU, the Service selects its pods, the
robots ConfigMap is the shipped example robot byte for byte and lays out again under the
mount as a robot that passes `cmd-planner robot check`."""

from __future__ import annotations

import base64
import pathlib
import subprocess
import sys

import pytest

yaml = pytest.importorskip("yaml")
kv = pytest.importorskip("kubernetes_validate", reason="kubernetes-validate is in requirements-dev.lock")

REPO = pathlib.Path(__file__).resolve().parents[1]
K8S = REPO / "deploy" / "kubernetes"
KUBERNETES_VERSION = "1.34.0"
"""The Kubernetes release whose schemas the manifests must satisfy (strict: no unknown fields)."""
MANIFESTS = sorted(K8S.glob("*.yaml"))


def _docs(path: pathlib.Path) -> list[dict]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d]


def _kind(kind: str) -> dict:
    (doc,) = [d for p in MANIFESTS for d in _docs(p) if d["kind"] == kind]
    return doc


def test_the_manifests_are_there():
    kinds = {d["kind"] for p in MANIFESTS for d in _docs(p)}
    assert {"Deployment", "Service", "HorizontalPodAutoscaler", "ConfigMap"} <= kinds


@pytest.mark.parametrize("path", MANIFESTS, ids=[p.name for p in MANIFESTS])
def test_manifest_validates_against_the_pinned_kubernetes_schemas(path):
    for doc in _docs(path):
        kv.validate(doc, KUBERNETES_VERSION, strict=True)  # raises ValidationError


@pytest.mark.parametrize("breakage", ["replicas_as_string", "unknown_field", "missing_containers"])
def test_the_validator_catches_a_broken_deployment(breakage):
    """Not vacuous: the same check rejects a Deployment with one thing broken."""
    dep = _kind("Deployment")
    if breakage == "replicas_as_string":
        dep["spec"]["replicas"] = "two"
    elif breakage == "unknown_field":
        dep["spec"]["template"]["spec"]["containers"][0]["imagePullPolicyy"] = "Always"
    else:
        del dep["spec"]["template"]["spec"]["containers"]
    with pytest.raises(kv.ValidationError):
        kv.validate(dep, KUBERNETES_VERSION, strict=True)


def test_the_autoscaler_scales_the_deployment_on_cpu():
    dep, hpa = _kind("Deployment"), _kind("HorizontalPodAutoscaler")
    ref = hpa["spec"]["scaleTargetRef"]
    assert (ref["kind"], ref["name"], ref["apiVersion"]) == ("Deployment", dep["metadata"]["name"], dep["apiVersion"])
    (metric,) = hpa["spec"]["metrics"]
    assert metric["type"] == "Resource" and metric["resource"]["name"] == "cpu"
    assert 1 <= hpa["spec"]["minReplicas"] <= hpa["spec"]["maxReplicas"]
    assert "replicas" not in dep["spec"]  # the autoscaler owns the count; an apply must not reset it
    container = dep["spec"]["template"]["spec"]["containers"][0]
    assert "cpu" in container["resources"]["requests"]  # utilisation is relative to the request


def test_deployment_probes_workers_and_drain():
    dep, svc = _kind("Deployment"), _kind("Service")
    c = dep["spec"]["template"]["spec"]["containers"][0]
    assert c["livenessProbe"]["httpGet"]["path"] == "/healthz"
    assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
    args = c["args"]
    assert "serve" not in args and "cmd-planner" not in args  # options of the image's entrypoint
    workers = int(args[args.index("--workers") + 1])
    assert workers == int(c["resources"]["requests"]["cpu"])  # one worker per requested core
    drain = float(args[args.index("--drain-timeout") + 1])
    assert dep["spec"]["template"]["spec"]["terminationGracePeriodSeconds"] > drain
    assert svc["spec"]["selector"] == dep["spec"]["selector"]["matchLabels"]
    assert svc["spec"]["ports"][0]["targetPort"] in {p["name"] for p in c["ports"]}


def _generated(*args: str) -> str:
    return subprocess.run([sys.executable, str(K8S / "make_robots_configmap.py"), *args],
                          capture_output=True, text=True, check=True).stdout


def test_robots_configmap_is_the_shipped_example_robot():
    folder = REPO / "robot_description" / "mini_cmd"
    assert (K8S / "robots-configmap.yaml").read_text() == _generated(str(folder)), \
        "regenerate: python deploy/kubernetes/make_robots_configmap.py robot_description/mini_cmd"


def test_mounted_robots_configmap_is_a_robot_that_passes_the_check(tmp_path):
    """Lay the ConfigMap out as the Deployment's volume does, then run the robot check on the
    params file that CMD_PLANNER_ROBOTS names there."""
    dep, cm = _kind("Deployment"), _kind("ConfigMap")
    pod = dep["spec"]["template"]["spec"]
    (volume,) = [v for v in pod["volumes"] if v.get("configMap", {}).get("name") == cm["metadata"]["name"]]
    c = pod["containers"][0]
    (mount,) = [m for m in c["volumeMounts"] if m["name"] == volume["name"]]
    assert mount["readOnly"] is True
    files = {k: v.encode() for k, v in cm.get("data", {}).items()}
    files |= {k: base64.b64decode(v) for k, v in cm.get("binaryData", {}).items()}
    items = volume["configMap"]["items"]
    assert {i["key"] for i in items} == set(files)  # every file is mounted, nothing missing
    root = tmp_path / "robots"
    for item in items:
        target = root / item["path"]
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(files[item["key"]])
    (env,) = [e for e in c["env"] if e["name"] == "CMD_PLANNER_ROBOTS"]
    params = []
    for p in env["value"].split(":"):
        assert p.startswith(mount["mountPath"] + "/")
        params.append(str(root / p[len(mount["mountPath"]) + 1:]))
    check = subprocess.run([sys.executable, "-m", "server", "robot", "check", *params],
                           capture_output=True, text=True, timeout=300, cwd=REPO)
    assert check.returncode == 0, check.stdout[-3000:] + check.stderr[-2000:]
