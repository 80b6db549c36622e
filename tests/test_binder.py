"""The Binder environment, built the way repo2docker builds it, and served.

A clean virtual environment gets ``binder/requirements.txt`` (the project and its
dependencies from ``pyproject.toml``), ``binder/postBuild`` runs in it, then
``jupyter server`` with the Voila extension serves ``voila/render/app.ipynb``,
also as the default URL (what the JupyterHub recipe in ``deploy/`` sets).

It downloads and installs about 700 MB of packages (3-6 minutes here), so it
runs only when ``AVPVIZ_BINDER_TEST=1`` (``make binder-test``); it is skipped
otherwise, also in ``make test``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest
from browser import free_port, wait_http

REPO = Path(__file__).resolve().parents[1]

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        os.environ.get("AVPVIZ_BINDER_TEST") != "1",
        reason="builds a Binder environment (minutes, network): set AVPVIZ_BINDER_TEST=1",
    ),
]


def _run(cmd, env, cwd=REPO, timeout=1200):
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def binder_env(tmp_path_factory):
    """A repo2docker-like environment: (env vars, venv dir, a copy of the repository)."""
    base = tmp_path_factory.mktemp("binder")
    # repo2docker builds from a clean checkout: no caches, artefacts or real data files.
    repo = base / "repo"
    files = _run(["git", "ls-files"], os.environ.copy()).split()
    for name in files:
        src = REPO / name
        if src.is_file():
            (repo / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, repo / name)
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "VIRTUAL_ENV", "JUPYTER_PATH")
    }
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env['PATH']}"
    env["HOME"] = str(base / "home")  # the image's user home: postBuild writes caches there
    env["AVPVIZ_CACHE"] = str(base / "home" / "cache")
    env["JUPYTER_CONFIG_DIR"] = str(base / "home" / "jupyter")
    _run(["pip", "install", "-q", "-r", "binder/requirements.txt"], env, cwd=repo)
    _run(["bash", "binder/postBuild"], env, cwd=repo)
    return env, venv, repo


def test_binder_env_has_no_gpu_packages(binder_env):
    env, _, _ = binder_env
    names = [
        line.split("==")[0].lower()
        for line in _run(["pip", "freeze"], env).splitlines()
        if "==" in line
    ]
    assert not [n for n in names if n.startswith("nvidia")], names
    assert "skops" not in names
    if sys.platform == "linux":
        assert "xgboost-cpu" in names and "xgboost" not in names


def test_postbuild_prebuilt_the_vega_bundle_and_template(binder_env):
    env, venv, _ = binder_env
    assert list(Path(env["AVPVIZ_CACHE"]).glob("jupyterchart-*.js"))
    assert list(venv.glob("share/jupyter/voila/templates/avpviz/index.html.j2"))
    assert list(venv.glob("etc/jupyter/jupyter_server_config.d/avpviz.json"))
    config = json.loads((venv / "etc/jupyter/jupyter_server_config.json").read_text())
    assert config["VoilaConfiguration"]["template"] == "avpviz"
    assert config["KernelRestarter"] == {"time_to_dead": 0.5, "restart_limit": 0}


def test_jupyter_server_serves_the_app_with_the_avpviz_template(binder_env):
    env, _, repo = binder_env
    port = free_port()
    log = (repo / "server.log").open("w")
    proc = subprocess.Popen(
        [
            "jupyter",
            "server",
            "--no-browser",
            f"--port={port}",
            "--ServerApp.token=",
            "--ServerApp.default_url=/voila/render/app.ipynb",
            "--allow-root",  # this machine runs as root; Binder and JupyterHub do not
            f"--ServerApp.root_dir={repo}",
        ],
        cwd=repo,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        wait_http(f"http://127.0.0.1:{port}/api", timeout=120, proc=proc)
        # The default URL (what a JupyterHub single-user server opens) is the app.
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=300) as r:
            assert r.url.endswith("/voila/render/app.ipynb")
            body = r.read().decode()
        assert "avp-disconnected" in body  # avpviz's template
        assert "cdn.jsdelivr.net" not in body
        assert "avpPageComplete = true" in body  # rendered to the end
        assert "Traceback" not in body
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    log_text = (repo / "server.log").read_text()
    assert "avpviz: kernel websockets send without Nagle delay" in log_text
    assert "avpviz: a closing Voila tab shuts its kernel down" in log_text
