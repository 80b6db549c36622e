"""Tests of avpviz.fetch against a local HTTP server (no test touches the internet).

Fixture CSVs are small synthetic files written into ``tmp_path`` at run time;
the real attack file is only read in place (``real_attack_file`` fixture).
"""

from __future__ import annotations

import functools
import hashlib
import os
import socket
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from avpviz import AVPDataError
from avpviz.fetch import (
    BASE_URL,
    REAL_FILES,
    count_data_rows,
    default_cache_dir,
    fetch_real,
    real_files_present,
)

HEADER = "Timestamp (s),ArmDisarm,DesiredSpeed (m/s),DataType\r\n"


def _write_csv(path: Path, rows: int, label: int = 0, newline_at_end: bool = True) -> Path:
    """A synthetic CSV with ``rows`` data rows (CRLF, like the real files)."""
    body = "".join(f"{k / 600:.6f},1,0.5,{label}\r\n" for k in range(rows))
    if not newline_at_end:
        body = body[:-2]
    path.write_bytes((HEADER + body).encode())
    return path


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class _Server:
    """A ThreadingHTTPServer on 127.0.0.1 serving one directory, counting GETs."""

    def __init__(self, directory: Path):
        self.directory = directory
        self.requests: list[str] = []
        server = self

        class Handler(SimpleHTTPRequestHandler):
            def do_GET(self):
                server.requests.append(self.path)
                super().do_GET()

            def log_message(self, *args):  # keep pytest output clean
                pass

        handler = functools.partial(Handler, directory=str(directory))
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        # A short poll interval keeps shutdown() from waiting its default 0.5 s.
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.01}, daemon=True
        )
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


@pytest.fixture
def served(tmp_path):
    """Three fixture files served locally, and a registry whose checks they pass."""
    root = tmp_path / "served"
    root.mkdir()
    sizes = {"AVP-Normal-Dataset.csv": 40, "AVP-Abnormal-Dataset-1.csv": 25}
    registry = {}
    for name, rows in sizes.items():
        path = _write_csv(root / name, rows, label=REAL_FILES[name]["label"])
        registry[name] = dict(REAL_FILES[name], sha256=_sha256(path), rows=rows)
    # The hash-less entry, like the real normal file: only the row count is checked.
    registry["AVP-Normal-Dataset.csv"]["sha256"] = None
    server = _Server(root)
    yield server, registry
    server.close()


@pytest.fixture
def closed_port_url():
    """URL of a port nothing listens on (bound, read, released)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return f"http://127.0.0.1:{port}/"


# --------------------------------------------------------------------------- registry


def test_registry_layout():
    assert set(REAL_FILES) == {
        "AVP-Normal-Dataset.csv",
        "AVP-Abnormal-Dataset-1.csv",
        "AVP-Abnormal-Dataset-2.csv",
    }
    assert {e["subset"] for e in REAL_FILES.values()} == {"Subset 1", "Subset 2", "Subset 3"}
    for name, entry in REAL_FILES.items():
        assert entry["label"] == (0 if "Normal" in name else 1)
        assert entry["rows"] > 0
        assert entry["sha256"] is None or len(entry["sha256"]) == 64
    assert BASE_URL.startswith("https://") and BASE_URL.endswith("/")


@pytest.mark.parametrize("rows", [0, 1, 7])
@pytest.mark.parametrize("newline_at_end", [True, False])
def test_count_data_rows(tmp_path, rows, newline_at_end):
    path = _write_csv(tmp_path / "x.csv", rows, newline_at_end=newline_at_end or rows == 0)
    assert count_data_rows(path) == rows


# --------------------------------------------------------------------------- download


def test_download_returns_checked_paths(served, tmp_path):
    server, registry = served
    cache = tmp_path / "cache"
    paths = fetch_real(cache, base_url=server.url, registry=registry)
    assert list(paths) == list(registry)
    for name, path in paths.items():
        assert path == cache / name
        assert path.read_bytes() == (server.directory / name).read_bytes()
    assert real_files_present(cache, registry=registry) == paths
    # pooch leaves no temporary files behind
    assert sorted(p.name for p in cache.iterdir()) == sorted(registry)


def test_second_call_does_not_download(served, tmp_path):
    server, registry = served
    cache = tmp_path / "cache"
    first = fetch_real(cache, base_url=server.url, registry=registry)
    assert len(server.requests) == len(registry)
    second = fetch_real(cache, base_url=server.url, registry=registry)
    assert second == first
    assert len(server.requests) == len(registry)


def test_files_subset_and_unknown_name(served, tmp_path):
    server, registry = served
    paths = fetch_real(
        tmp_path, files="AVP-Normal-Dataset.csv", base_url=server.url, registry=registry
    )
    assert list(paths) == ["AVP-Normal-Dataset.csv"]
    assert server.requests == ["/AVP-Normal-Dataset.csv"]
    with pytest.raises(AVPDataError, match=r"unknown real file\(s\) 'nope.csv'; known: AVP-"):
        fetch_real(tmp_path, files=["nope.csv"], base_url=server.url, registry=registry)


def test_hash_mismatch_raises_and_leaves_no_file(served, tmp_path):
    server, registry = served
    name = "AVP-Abnormal-Dataset-1.csv"
    registry[name]["sha256"] = "0" * 64
    cache = tmp_path / "cache"
    with pytest.raises(
        AVPDataError, match=rf"downloaded {name} but its sha256 differs .* by hand into"
    ):
        fetch_real(cache, files=[name], base_url=server.url, registry=registry)
    assert not (cache / name).exists()
    assert list(cache.iterdir()) == []  # pooch's temporary file is gone too


def test_damaged_cached_file_is_replaced(served, tmp_path):
    server, registry = served
    name = "AVP-Abnormal-Dataset-1.csv"
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / name).write_text("damaged\r\n")
    assert real_files_present(cache, registry=registry)[name] is None
    assert (cache / name).exists()  # real_files_present only looks
    paths = fetch_real(cache, files=[name], base_url=server.url, registry=registry)
    assert paths[name].read_bytes() == (server.directory / name).read_bytes()
    assert server.requests == [f"/{name}"]


@pytest.mark.parametrize("served_rows", [39, 41])
def test_wrong_row_count_of_normal_file(served, tmp_path, served_rows):
    server, registry = served
    name = "AVP-Normal-Dataset.csv"
    _write_csv(server.directory / name, served_rows)  # hash unknown: rows are the check
    cache = tmp_path / "cache"
    with pytest.raises(
        AVPDataError,
        match=rf"downloaded {name} but it has {served_rows} data rows, expected 40 .*removed it",
    ):
        fetch_real(cache, files=[name], base_url=server.url, registry=registry)
    assert not (cache / name).exists()


def test_http_404(served, tmp_path):
    server, registry = served
    name = "AVP-Normal-Dataset.csv"
    (server.directory / name).unlink()
    with pytest.raises(AVPDataError, match=rf"cannot download {name} \(HTTP 404 .*\): download"):
        fetch_real(tmp_path, files=[name], base_url=server.url, registry=registry)
    assert not (tmp_path / name).exists()


def test_server_down_message_names_url_and_directory(closed_port_url, tmp_path, served):
    _, registry = served
    cache = tmp_path / "cache"
    first, *rest = list(registry)
    url = closed_port_url + first
    with pytest.raises(AVPDataError) as info:
        fetch_real(cache, base_url=closed_port_url, registry=registry, timeout=5)
    message = str(info.value)
    assert message == (
        f"cannot download {first} (offline?): download {url} by hand into {cache}{os.sep}"
        f" (also missing: {', '.join(rest)})"
    )
    assert "\n" not in message


def test_file_placed_by_hand_is_used_offline(served, closed_port_url, tmp_path):
    server, registry = served
    cache = tmp_path / "cache"
    cache.mkdir()
    for name in registry:
        (cache / name).write_bytes((server.directory / name).read_bytes())
    paths = fetch_real(cache, base_url=closed_port_url, registry=registry)
    assert paths == {name: cache / name for name in registry}


# --------------------------------------------------------------------------- progress


def test_progress_callable_sees_increasing_bytes(tmp_path):
    root = tmp_path / "served"
    root.mkdir()
    name = "AVP-Normal-Dataset.csv"
    path = _write_csv(root / name, 20_000)  # about 330 kB: several 64 KiB chunks
    size = path.stat().st_size
    registry = {name: dict(REAL_FILES[name], rows=20_000)}
    calls = []
    server = _Server(root)
    try:
        fetch_real(
            tmp_path / "cache",
            base_url=server.url,
            registry=registry,
            progress=lambda *args: calls.append(args),
        )
    finally:
        server.close()
    assert {c[0] for c in calls} == {name}
    assert {c[2] for c in calls} == {size}
    done = [c[1] for c in calls]
    assert len(done) > 2
    assert all(a < b for a, b in zip(done, done[1:], strict=False))
    assert done[-1] == size


def test_progress_true_draws_on_stderr(served, tmp_path, capfd):
    server, registry = served
    fetch_real(tmp_path, base_url=server.url, registry=registry, progress=True)
    captured = capfd.readouterr()
    assert captured.out == ""
    for name in registry:
        assert f"{name} [" in captured.err
    assert captured.err.count("100%") == len(registry)


def test_quiet_by_default(served, tmp_path, capfd):
    # capfd, not capsys: pooch's log handler holds the stderr of import time
    server, registry = served
    fetch_real(tmp_path, base_url=server.url, registry=registry)
    assert capfd.readouterr() == ("", "")


@pytest.mark.parametrize("bad", ["yes", 3])
def test_progress_type_checked(bad, tmp_path, closed_port_url):
    with pytest.raises(TypeError, match="progress must be None, True or a callable"):
        fetch_real(tmp_path, base_url=closed_port_url, progress=bad)


@pytest.mark.parametrize("bad", [0, -1, "30"])
def test_timeout_checked(bad, tmp_path, closed_port_url):
    with pytest.raises(AVPDataError, match="timeout must be a positive number of seconds"):
        fetch_real(tmp_path, base_url=closed_port_url, timeout=bad)


# --------------------------------------------------------------------------- environment


def test_avpviz_cache_env_honoured(served, tmp_path, monkeypatch):
    server, registry = served
    cache = tmp_path / "env-cache"
    monkeypatch.setenv("AVPVIZ_CACHE", str(cache))
    assert default_cache_dir() == cache
    assert real_files_present(registry=registry) == dict.fromkeys(registry)
    paths = fetch_real(base_url=server.url, registry=registry)
    assert all(p.parent == cache for p in paths.values())
    assert real_files_present(registry=registry) == paths


def test_default_cache_dir_without_env(monkeypatch):
    monkeypatch.delenv("AVPVIZ_CACHE", raising=False)
    assert default_cache_dir().name == "avpviz"


def test_avpviz_base_url_env_honoured(served, tmp_path, monkeypatch):
    server, registry = served
    monkeypatch.setenv("AVPVIZ_BASE_URL", server.url.rstrip("/"))  # slash added
    fetch_real(tmp_path, registry=registry)
    assert sorted(server.requests) == sorted(f"/{n}" for n in registry)


def test_real_files_present_offline_on_empty_dir(tmp_path):
    assert real_files_present(tmp_path / "absent") == dict.fromkeys(REAL_FILES)


# --------------------------------------------------------------------------- real file


def test_registry_matches_real_attack_file(real_attack_file):
    entry = REAL_FILES[real_attack_file.name]
    assert _sha256(real_attack_file) == entry["sha256"]
    assert count_data_rows(real_attack_file) == entry["rows"]


def test_real_attack_file_passes_real_registry_entry(real_attack_file, tmp_path):
    server = _Server(real_attack_file.parent)  # served in place, never copied into the repo
    try:
        name = real_attack_file.name
        paths = fetch_real(tmp_path, files=[name], base_url=server.url)
        assert paths == {name: tmp_path / name}
        assert real_files_present(tmp_path)[name] == tmp_path / name
    finally:
        server.close()
