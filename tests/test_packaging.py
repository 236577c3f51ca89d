"""``pip install .`` (not editable) gives a working planner outside the source tree.

The repository's files are copied to a temporary folder and built and installed from
there, with pip's ordinary build, into a fresh venv. That venv sees the third-party
packages of the one running the tests (their folder named in a ``.pth`` file, and their own
``.pth`` hooks copied, all but the editable install's), never this checkout. Then, from a
folder that holds no package: the wheel carries the robot description and the web assets;
``cmd-plan`` gives the same plan as this checkout; ``cmd-planner serve`` serves the OpenAPI
document, the API page, the robot and the 3D view; and the CLI's test file passes against
the installed package.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import time
import urllib.request
import zipfile

import pytest

import planner_core as pc
from tests._scenarios import request

REPO = pathlib.Path(__file__).resolve().parents[1]
_NOT_SOURCE = (".git", ".venv", "venv", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache",
               ".hypothesis", ".ruff_cache", "tests", "docs", "deploy")
TESTS_RUN_INSTALLED = ["tests/test_cli.py"]
"""Test files that also run against the installed package: the CLI reaches the robot
description and the contract. (The serve test below covers the server's assets; the whole
suite twice would double CI's time.)"""


def _env() -> dict[str, str]:
    # Nothing may point back at this checkout.
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, pathlib.Path]:
    tmp = tmp_path_factory.mktemp("packaging")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*_NOT_SOURCE))
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = pathlib.Path(subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                       capture_output=True, text=True, check=True).stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "_cmd_planner_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    for pth in {f for d in deps for f in pathlib.Path(d).glob("*.pth")}:  # e.g. cmeel's, for pinocchio
        if not pth.name.startswith("__editable__") and not (site / pth.name).exists():
            shutil.copy(pth, site / pth.name)
    wheels = tmp / "wheels"
    build = subprocess.run([py, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(src)],
                           capture_output=True, text=True, timeout=600, env=_env(), cwd=tmp)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    (wheel,) = wheels.glob("cmd_planner-*.whl")
    inst = subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True, timeout=300, env=_env(), cwd=tmp)
    assert inst.returncode == 0, inst.stdout[-3000:] + inst.stderr[-3000:]
    outside = tmp / "outside"
    outside.mkdir()
    return {"venv": venv, "py": py, "wheel": wheel, "site": site, "outside": outside}


def _run(installed, *cmd: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout, env=_env(),
                          cwd=installed["outside"], **kw)


def test_wheel_carries_the_data_and_not_the_tests(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for data in ("robot_description/cmd_robot.urdf", "robot_description/cmd_robot.params.json",
                 "robot_description/test_models/pendulum.urdf", "web_assets/openapi.json",
                 "web_assets/index.html"):
        assert data in names
    shipped = {p.relative_to(REPO).as_posix() for p in (REPO / "robot_description").rglob("*")
               if p.is_file() and p.suffix in (".urdf", ".json", ".stl", ".STL", ".dae", ".obj")}
    assert shipped <= names, shipped - names  # every robot file, meshes of added robots too
    assert not any(n.startswith("tests/") for n in names)


def test_installed_modules_come_from_the_venv(installed):
    code = ("import json, planner_core, server.api, server.scene, robot_description, web_assets;"
            "print(json.dumps([m.__file__ for m in (planner_core, server.api, server.scene,"
            " robot_description, web_assets)] + [str(robot_description.path('cmd_robot.urdf')),"
            " str(web_assets.path('openapi.json'))]))")
    p = _run(installed, str(installed["py"]), "-c", code)
    assert p.returncode == 0, p.stderr
    for f in json.loads(p.stdout):
        path = pathlib.Path(f).resolve()
        assert path.is_relative_to(installed["site"].resolve()), path
        assert not path.is_relative_to(REPO), path
        assert path.exists()


def test_cmd_plan_from_the_wheel_gives_this_checkouts_plan(installed, tmp_path):
    req = request("narrow_gap")
    (tmp_path / "req.json").write_text(json.dumps(req))
    p = _run(installed, str(installed["venv"] / "bin" / "cmd-plan"), str(tmp_path / "req.json"))
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads(p.stdout)
    ref = pc.plan(req)
    assert got["duration"] == pytest.approx(ref.duration, rel=1e-9)
    assert got["diagnostics"]["certified"] is True


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_from_the_wheel_serves_its_assets_and_the_3d_view(installed):
    viser_port = _free_port()
    proc = subprocess.Popen([str(installed["venv"] / "bin" / "cmd-planner"), "serve", "--port", "0",
                             "--viser-port", str(viser_port), "--workers", "1", "--no-warm"],
                            cwd=installed["outside"], env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    events: list[dict] = []
    try:
        deadline = time.monotonic() + 120
        port = None
        assert proc.stderr is not None
        while time.monotonic() < deadline and not any(e.get("event") in ("scene_started", "scene_failed")
                                                      for e in events):
            line = proc.stderr.readline()
            if not line:
                break
            try:
                events.append(json.loads(line))
            except ValueError:
                events.append({"event": "text", "line": line})
            if events[-1].get("event") == "listening":
                port = events[-1]["port"]
        assert port is not None, events
        assert any(e.get("event") == "scene_started" for e in events), events
        base = f"http://127.0.0.1:{port}"
        spec = json.loads(urllib.request.urlopen(f"{base}/openapi.json", timeout=30).read())
        shipped = json.loads((REPO / "web_assets" / "openapi.json").read_text())
        assert spec["info"]["title"] == shipped["info"]["title"]
        page = urllib.request.urlopen(f"{base}/", timeout=30)
        assert page.status == 200 and "text/html" in page.headers["Content-Type"]
        robot = urllib.request.urlopen(f"{base}/v1/robot", timeout=60)
        assert robot.status == 200
        view = urllib.request.urlopen(f"http://127.0.0.1:{viser_port}/", timeout=30)
        assert view.status == 200
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
    assert rc == 0
    assert not any("Traceback" in e.get("line", "") for e in events)


def test_cli_tests_pass_against_the_installed_package(installed):
    out = installed["outside"]
    shutil.copytree(REPO / "tests", out / "tests", ignore=shutil.ignore_patterns("__pycache__", "bench"))
    shutil.copy(REPO / "pyproject.toml", out / "pyproject.toml")  # the pytest settings only; no package here
    p = _run(installed, str(installed["py"]), "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
             *TESTS_RUN_INSTALLED, timeout=900)
    assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-2000:]
    assert " passed" in p.stdout
