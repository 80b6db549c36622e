"""Download of the three real AVP-Dataset files into a local cache.

The files live in the public repository ``github.com/mehrab-abrar/AVP-Dataset``
(published with the paper, no licence: they are downloaded by each user, never
shipped with avpviz). :func:`fetch_real` downloads what is missing with pooch,
checks each file (sha256 where known, data-row count always) and returns the
local paths; :func:`real_files_present` says what is already there without
touching the network.

Every failure (offline, HTTP error, wrong hash, wrong row count) raises
:class:`~avpviz.errors.AVPDataError` with one line saying what failed and which
URL to download by hand into which directory.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

import pooch

from avpviz.errors import AVPDataError

__all__ = [
    "BASE_URL",
    "COMMIT",
    "REAL_FILES",
    "count_data_rows",
    "default_cache_dir",
    "fetch_real",
    "real_files_present",
]

#: The commit the hashes below were taken from (2024-04-14, the newest as of 2026-12).
#: Pinned, not ``main``: a later push to the branch would change the files under the same
#: URL and fail their checks for every user at once.
COMMIT = "991fedd9662cf74fdf52d0e99e31a97fb2ec8fe5"

#: Where the raw files are served: the repository at :data:`COMMIT`.
BASE_URL = f"https://raw.githubusercontent.com/mehrab-abrar/AVP-Dataset/{COMMIT}/"

#: The real files: name -> sha256 (``None``: not known, only the row count is
#: checked), number of data rows (header excluded), the paper's subset, label.
REAL_FILES: dict[str, dict] = {
    "AVP-Normal-Dataset.csv": {
        "sha256": None,
        "rows": 45_001,
        "subset": "Subset 1",
        "label": 0,
    },
    "AVP-Abnormal-Dataset-1.csv": {
        "sha256": "077fc4a9a2da878cf574f99c12abb115cddfffd5b39acf0828baa11b7bf5bb3e",
        "rows": 16_119,
        "subset": "Subset 2",
        "label": 1,
    },
    "AVP-Abnormal-Dataset-2.csv": {
        "sha256": "fa8625a4d9dc3fae52930847056a1d3750048fe2141deb5c478bea1fe9988d91",
        "rows": 27_856,
        "subset": "Subset 3",
        "label": 1,
    },
}

ProgressCallback = Callable[[str, int, "int | None"], Any]

_CHUNK = 64 * 1024  # download chunk [B]; pooch's 1 KiB default means 4,000 writes a file
_READ_BLOCK = 1024 * 1024  # block for hashing and line counting [B]


def default_cache_dir() -> Path:
    """Directory the real files are cached in.

    Returns
    -------
    pathlib.Path
        ``$AVPVIZ_CACHE`` when that environment variable is set and not empty,
        otherwise the user cache directory of the platform for ``avpviz``
        (``pooch.os_cache("avpviz")``, e.g. ``~/.cache/avpviz`` on Linux).
    """
    env = os.environ.get("AVPVIZ_CACHE", "").strip()
    if env:
        return Path(env).expanduser()
    return Path(pooch.os_cache("avpviz"))


def real_files_present(
    directory: str | os.PathLike | None = None,
    registry: Mapping[str, Mapping] | None = None,
) -> dict[str, Path | None]:
    """Which real files are already in the cache and pass their checks.

    No network access and no side effect: a file that fails its check is
    reported as absent but not removed (:func:`fetch_real` replaces it).

    Parameters
    ----------
    directory : path-like, optional
        Cache directory; default :func:`default_cache_dir`.
    registry : mapping, optional
        Replacement for :data:`REAL_FILES` (same entry layout), for tests.

    Returns
    -------
    dict of str to pathlib.Path or None
        For each file of the registry, its path when present and valid
        (sha256 matches where known, data-row count matches), else ``None``.
    """
    registry = REAL_FILES if registry is None else registry
    directory = _resolve_directory(directory)
    present: dict[str, Path | None] = {}
    for name, entry in registry.items():
        path = directory / name
        present[name] = path if path.is_file() and _check_file(path, entry) is None else None
    return present


def fetch_real(
    directory: str | os.PathLike | None = None,
    files: Iterable[str] | str | None = None,
    base_url: str | None = None,
    progress: bool | ProgressCallback | None = None,
    timeout: float = 30,
    registry: Mapping[str, Mapping] | None = None,
) -> dict[str, Path]:
    """Download the real AVP files that are missing and return their paths.

    A cached file that passes its checks is not downloaded again. A download
    is streamed to a temporary file and kept only if pooch finds the sha256
    right (when known) and the data-row count (lines minus the header) equals
    the registry's; a file that fails is removed from the cache.

    Parameters
    ----------
    directory : path-like, optional
        Cache directory; default :func:`default_cache_dir` (``$AVPVIZ_CACHE``).
    files : str or iterable of str, optional
        File names to fetch (keys of :data:`REAL_FILES`); default all three.
    base_url : str, optional
        URL prefix the names are appended to; default ``$AVPVIZ_BASE_URL`` if
        set, else :data:`BASE_URL`.
    progress : None, True or callable, optional
        ``None``: quiet. ``True``: a text progress bar on stderr.
        A callable: called as ``progress(name, done_bytes, total_bytes)`` with
        non-decreasing ``done_bytes`` [B]; ``total_bytes`` is the server's
        Content-Length [B], or ``None`` when the server sends none.
    timeout : float, optional
        Seconds to wait for the server to connect or send data [s].
    registry : mapping, optional
        Replacement for :data:`REAL_FILES` (same entry layout), for tests.

    Returns
    -------
    dict of str to pathlib.Path
        Local path of each requested file, in registry order.

    Raises
    ------
    AVPDataError
        Unknown file name, or a file that cannot be downloaded (offline, HTTP
        error, sha256 or row-count mismatch, cache not writable). The message
        names the URL to download by hand and the directory to put it in.
    """
    registry = REAL_FILES if registry is None else registry
    directory = _resolve_directory(directory)
    base_url = _resolve_base_url(base_url)
    names = _select(files, registry)
    if not (isinstance(timeout, int | float) and timeout > 0):
        raise AVPDataError(f"timeout must be a positive number of seconds, got {timeout!r}")
    if not (progress is None or progress is True or callable(progress)):
        raise TypeError(f"progress must be None, True or a callable, got {progress!r}")

    paths: dict[str, Path] = {}
    for i, name in enumerate(names):
        entry = registry[name]
        path = directory / name
        url = base_url + name
        if path.is_file():
            if _check_file(path, entry) is None:
                paths[name] = path
                continue
            # A stale or damaged copy: drop it so that only a checked file is ever in place.
            path.unlink()
        missing = [n for n in names[i + 1 :] if not (directory / n).is_file()]
        _download(name, url, entry, directory, progress, timeout, missing)
        paths[name] = path
    return paths


# --------------------------------------------------------------------------- helpers


def _resolve_directory(directory: str | os.PathLike | None) -> Path:
    return default_cache_dir() if directory is None else Path(directory).expanduser()


def _resolve_base_url(base_url: str | None) -> str:
    if base_url is None:
        base_url = os.environ.get("AVPVIZ_BASE_URL", "").strip() or BASE_URL
    return base_url.rstrip("/") + "/"


def _select(files: Iterable[str] | str | None, registry: Mapping[str, Mapping]) -> list[str]:
    if files is None:
        return list(registry)
    wanted = [files] if isinstance(files, str) else list(files)
    unknown = [f for f in wanted if f not in registry]
    if unknown:
        raise AVPDataError(
            f"unknown real file(s) {', '.join(map(repr, unknown))}; known: {', '.join(registry)}"
        )
    return [name for name in registry if name in wanted]  # registry order, no duplicates


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(_READ_BLOCK):
            digest.update(block)
    return digest.hexdigest()


def count_data_rows(path: str | os.PathLike) -> int:
    r"""Number of data rows of a CSV file: its lines minus the header line.

    Counts newline bytes in blocks (no parsing), so a last line without a
    terminating newline counts too; ``\r\n`` endings count once.

    Parameters
    ----------
    path : path-like
        The CSV file.

    Returns
    -------
    int
        ``lines - 1`` (0 for an empty file).
    """
    lines = 0
    last = b"\n"
    with open(path, "rb") as fh:
        while block := fh.read(_READ_BLOCK):
            lines += block.count(b"\n")
            last = block[-1:]
    if last != b"\n":
        lines += 1
    return max(lines - 1, 0)


def _check_file(path: Path, entry: Mapping) -> str | None:
    """Why ``path`` fails the registry entry's checks, or ``None`` if it passes."""
    expected = entry.get("sha256")
    if expected:
        got = _sha256(path)
        if got != expected.lower():
            return f"sha256 {got[:12]}... differs from the expected {expected[:12]}..."
    rows = entry.get("rows")
    if rows is not None:
        got_rows = count_data_rows(path)
        if got_rows != rows:
            return f"has {got_rows} data rows, expected {rows}"
    return None


def _download(
    name: str,
    url: str,
    entry: Mapping,
    directory: Path,
    progress: bool | ProgressCallback | None,
    timeout: float,
    missing_after: list[str],
) -> None:
    """Download one file with pooch, check it, or raise the one-line error."""
    import requests  # pooch's own HTTP client; imported late like pooch does

    by_hand = f"download {url} by hand into {directory}{os.sep}"
    also = f" (also missing: {', '.join(missing_after)})" if missing_after else ""
    bar = _progress_bar(name, progress)
    downloader = pooch.HTTPDownloader(progressbar=bar or False, chunk_size=_CHUNK, timeout=timeout)
    sha = entry.get("sha256")
    try:
        with _quiet_pooch():
            pooch.retrieve(
                url,
                known_hash=f"sha256:{sha.lower()}" if sha else None,
                fname=name,
                path=directory,
                downloader=downloader,
            )
    except requests.exceptions.HTTPError as exc:
        status = exc.response.status_code if exc.response is not None else "error"
        reason = exc.response.reason if exc.response is not None else ""
        raise AVPDataError(
            f"cannot download {name} (HTTP {status} {reason}): {by_hand}{also}"
        ) from exc
    except (requests.exceptions.ConnectionError, requests.exceptions.Timeout) as exc:
        raise AVPDataError(f"cannot download {name} (offline?): {by_hand}{also}") from exc
    except requests.exceptions.RequestException as exc:
        raise AVPDataError(
            f"cannot download {name} ({type(exc).__name__}): {by_hand}{also}"
        ) from exc
    except ValueError as exc:  # pooch's hash mismatch; it already deleted the download
        raise AVPDataError(
            f"downloaded {name} but its sha256 differs from the expected {str(sha)[:12]}... "
            f"(corrupted in transit, or changed upstream and avpviz.fetch.REAL_FILES needs the "
            f"new hash), deleted it: {by_hand}{also}"
        ) from exc
    except OSError as exc:
        raise AVPDataError(
            f"cannot write {name} into the cache ({exc.strerror or exc}): {by_hand}{also}"
        ) from exc
    finally:
        if bar is not None:
            bar.finish()
    path = directory / name
    problem = _check_file(path, entry)
    if problem is not None:
        path.unlink(missing_ok=True)
        raise AVPDataError(
            f"downloaded {name} but it {problem} (truncated or changed upstream?), "
            f"removed it: {by_hand}{also}"
        )


@contextlib.contextmanager
def _quiet_pooch() -> Iterator[None]:
    """Silence pooch's INFO log lines ("Downloading data from ...") for the call."""
    logger = pooch.get_logger()
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(level)


def _progress_bar(name: str, progress: bool | ProgressCallback | None) -> _Progress | None:
    if progress is None or progress is False:
        return None
    if progress is True:
        return _Progress(name, _TextBar(name, sys.stderr))
    return _Progress(name, progress)


class _Progress:
    """The tqdm-like object pooch's HTTPDownloader drives (``total``, ``update``,
    ``reset``, ``close``), turned into calls ``callback(name, done, total)``.

    pooch adds its chunk size per chunk (so the count overshoots on the last
    chunk, and on gzip-encoded transfers), then calls ``reset()`` and
    ``update(total)``; the count is clipped to the total and never reported
    decreasing.
    """

    def __init__(self, name: str, callback: ProgressCallback):
        self.name = name
        self.callback = callback
        self.total = 0  # set by pooch from Content-Length [B]; 0 when not sent
        self._done = 0
        self._reported = -1

    def update(self, n: int) -> None:
        self._done += n
        self._report()

    def reset(self) -> None:
        self._done = 0  # pooch follows with update(total): nothing reported here

    def close(self) -> None:
        self._report()

    def finish(self) -> None:
        if isinstance(self.callback, _TextBar):
            self.callback.close()

    def _report(self) -> None:
        total = self.total or None
        done = min(self._done, total) if total else self._done
        if done > self._reported:
            self._reported = done
            self.callback(self.name, done, total)


class _TextBar:
    """A one-line text progress bar, redrawn in place (used when tqdm is absent)."""

    def __init__(self, name: str, stream: TextIO, width: int = 30):
        self.name = name
        self.stream = stream
        self.width = width
        self._last: str | None = None
        self._drawn = False

    def __call__(self, name: str, done: int, total: int | None) -> None:
        if total:
            frac = done / total
            fill = int(self.width * frac)
            text = (
                f"{name} [{'#' * fill}{'.' * (self.width - fill)}] "
                f"{100 * frac:3.0f}% {done / 1e6:.1f}/{total / 1e6:.1f} MB"
            )
        else:
            text = f"{name} {done / 1e6:.1f} MB"
        if text != self._last:  # redraw only when the visible text changes
            self.stream.write("\r" + text)
            self.stream.flush()
            self._last = text
            self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
