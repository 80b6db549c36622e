"""Load, validate, segment and audit AVP logs.

One reader serves the real AVP-Dataset CSV files (14-column header with units,
CRLF line endings, empty obstacle-distance cells), files written with the
paper's Table I names, files with the canonical names of :mod:`avpviz.schema`,
and the simulator's files (which use the real header). Every problem with a
file raises :class:`~avpviz.errors.AVPDataError` with one line naming the file
and the problem; nothing already loaded is changed, because a
:class:`Dataset` is immutable and loading returns a new one.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import math
import os
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from avpviz import _utils, schema
from avpviz.errors import AVPDataError

#: Largest file the loader reads [bytes] (after decompression). The real
#: normal subset is about 4.5 MB; 100 MB leaves room for longer logs while
#: refusing what would not fit a 1-2 GB Binder pod.
MAX_BYTES = 100 * 2**20

#: A time step more than this many times the median step starts a new run.
GAP_FACTOR = 20.0

#: Columns that may not hold missing readings (an empty cell or 'nan'); all
#: others may (the real files have both in ObstacleDistance), and the audit
#: counts them.
NO_EMPTY = ("t", "label")

_MAGIC = {
    b"PK\x03\x04": "a zip archive or spreadsheet (.xlsx/.ods): export it as CSV",
    b"\xd0\xcf\x11\xe0": "an old Excel spreadsheet (.xls): export it as CSV",
    b"%PDF": "a PDF document",
    b"\x89PNG": "a PNG image",
    b"\xff\xd8\xff": "a JPEG image",
    b"PAR1": "a Parquet file",
}


# --------------------------------------------------------------------------- reading


def _read_bytes(source: Any, name: str | None, max_bytes: int) -> tuple[bytes, str]:
    """Raw bytes and a display name from a path, bytes or a binary file object."""
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        name = name or path.name
        if not path.exists():
            raise AVPDataError("file not found", name)
        if path.is_dir():
            raise AVPDataError("is a folder, not a file", name)
        size = path.stat().st_size
        if size > max_bytes:
            raise AVPDataError(
                f"file is {size / 2**20:.1f} MiB, above the {max_bytes / 2**20:.0f} MiB limit", name
            )
        try:
            return path.read_bytes(), name
        except OSError as exc:
            raise AVPDataError(f"cannot be read ({exc.strerror or exc})", name) from None
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
    elif hasattr(source, "read"):
        data = source.read(max_bytes + 1)
        if isinstance(data, str):
            data = data.encode("utf-8")
    else:
        raise AVPDataError(f"cannot read a {type(source).__name__}", name)
    name = name or getattr(source, "name", None) or "<data>"
    name = Path(str(name)).name
    if len(data) > max_bytes:
        raise AVPDataError(f"file is above the {max_bytes / 2**20:.0f} MiB limit", name)
    return data, name


def _wide_encoding(data: bytes) -> str | None:
    """'UTF-16' / 'UTF-32' when the bytes are text in one of them (by BOM or zero pattern)."""
    boms = (
        (b"\xff\xfe\x00\x00", "UTF-32"),
        (b"\x00\x00\xfe\xff", "UTF-32"),
        (b"\xff\xfe", "UTF-16"),
        (b"\xfe\xff", "UTF-16"),
    )
    for bom, what in boms:
        if data.startswith(bom):
            return what
    head = data[:4096]
    head = head[: len(head) - len(head) % 4]
    if len(head) < 8 or b"\x00" not in head:
        return None
    # ASCII text: UTF-32 has one text byte and three zeros per character, UTF-16 one zero.
    for what, width, text in (
        ("UTF-32", 4, 0),
        ("UTF-32", 4, 3),
        ("UTF-16", 2, 0),
        ("UTF-16", 2, 1),
    ):
        lanes = [head[i::width] for i in range(width)]
        if (
            0 not in lanes[text]
            and lanes[text].isascii()
            and all(set(lanes[i]) == {0} for i in range(width) if i != text)
        ):
            return what
    return None


def _decode(data: bytes, name: str, max_bytes: int) -> str:
    """Text of a file: gunzip when compressed, refuse binary, decode UTF-8."""
    if data[:2] == b"\x1f\x8b":
        try:
            with gzip.GzipFile(fileobj=io.BytesIO(data)) as fh:
                data = fh.read(max_bytes + 1)
        except (OSError, EOFError, zlib.error) as exc:
            raise AVPDataError(f"is a damaged gzip file ({exc})", name) from None
        if len(data) > max_bytes:
            raise AVPDataError(
                f"decompresses to more than the {max_bytes / 2**20:.0f} MiB limit", name
            )
    if not data.strip():
        raise AVPDataError("file is empty", name)
    for magic, what in _MAGIC.items():
        if data.startswith(magic):
            raise AVPDataError(f"is {what}, not a CSV file", name)
    encoding = _wide_encoding(data)
    if encoding:
        raise AVPDataError(f"is {encoding} text: save it as UTF-8", name)
    if b"\x00" in data[:65536]:
        raise AVPDataError("is a binary file, not a CSV text file", name)
    try:
        text = data.decode("utf-8-sig")  # also drops a byte-order mark
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise AVPDataError(
            f"is not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); save it as UTF-8",
            name,
        ) from None
    head = text.lstrip()[:200].lower()
    if head.startswith(("<!doctype", "<html", "<?xml", "<")):
        raise AVPDataError(
            "looks like an HTML/XML page, not a CSV file (a web page saved instead of the raw file?)",
            name,
        )
    if head.startswith(("{", "[")):
        raise AVPDataError("looks like JSON, not a CSV file", name)
    return text


def _split_rows(text: str, name: str) -> tuple[list[str], list[str], np.ndarray, bool]:
    """Header, data lines and their 1-based line numbers, whether fields are quoted.

    Checks that every line has the header's number of fields; the lines are split
    into fields only when needed (:func:`_fields`, the slow path), since counting
    commas is several times faster than splitting on them.
    """
    lines = text.splitlines()
    numbers = [i + 1 for i, line in enumerate(lines) if line.strip()]
    lines = [line for line in lines if line.strip()]
    quoted = '"' in text  # quoted fields: let the csv module split them
    if quoted:
        rows = list(csv.reader(lines))
        header_fields, counts = rows[0], [len(row) for row in rows[1:]]
    else:
        header_fields = lines[0].split(",")
        counts = [line.count(",") + 1 for line in lines[1:]]
    header = [h.strip() for h in header_fields]
    if len(header) < 2:
        raise AVPDataError(
            "has no comma-separated header (is it a CSV file? expected a header like 'Timestamp (s),...')",
            name,
        )
    if not counts:
        raise AVPDataError("has a header but no data rows", name)
    n = len(header)
    for count, number in zip(counts, numbers[1:], strict=True):
        if count != n:
            raise AVPDataError(f"line {number} has {count} fields, the header has {n}", name)
    return header, lines[1:], np.asarray(numbers[1:]), quoted


def _fields(lines: list[str], quoted: bool) -> list[list[str]]:
    """The data lines split into fields."""
    return list(csv.reader(lines)) if quoted else [line.split(",") for line in lines]


def _map_header(header: list[str], name: str) -> dict[str, str]:
    """File header -> column name (canonical where known, else kept as is)."""
    mapping: dict[str, str] = {}
    seen: dict[str, str] = {}
    for h in header:
        if not h:
            raise AVPDataError("has an empty column name in its header", name)
        canon = schema.canonical_name(h) or h
        if canon in seen:
            raise AVPDataError(f"columns '{seen[canon]}' and '{h}' both mean '{canon}'", name)
        seen[canon] = h
        mapping[h] = canon
    missing = [c for c in schema.REQUIRED if c not in seen]
    if missing:
        described = ", ".join(f"{c} ({_real_header(c)})" for c in missing)
        raise AVPDataError(f"missing required columns: {described}", name)
    return mapping


def _real_header(canon: str) -> str:
    for col in schema.COLUMNS:
        if col.name == canon:
            return col.real_header or canon
    return canon


def _fast_numbers(
    text: str, header: list[str], mapping: dict[str, str], lines: np.ndarray, name: str
) -> dict[str, np.ndarray] | None:
    """All columns as float through pandas' C parser; None when a cell is not a number."""
    try:
        raw = pd.read_csv(
            io.StringIO(text),
            header=0,
            names=header,
            dtype=np.float64,
            na_values=["", "nan", "NaN"],
            keep_default_na=False,
            skipinitialspace=True,
        )
    except (ValueError, pd.errors.ParserError):
        return None
    if len(raw) != len(lines):
        return None
    columns = {}
    for h in header:
        values = raw[h].to_numpy()
        bad = np.isinf(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise AVPDataError(
                f"column '{h}' has a non-finite value '{values[i]}' on line {lines[i]}", name
            )
        if mapping[h] in NO_EMPTY and np.isnan(values).any():
            i = int(np.argmax(np.isnan(values)))
            raise AVPDataError(f"column '{h}' has an empty value on line {lines[i]}", name)
        columns[mapping[h]] = values
    return columns


def _to_numbers(
    values: np.ndarray, column: str, header: str, lines: np.ndarray, name: str
) -> np.ndarray:
    """Parse one column of strings to float, with messages naming the first bad line."""
    try:  # fast path: every cell a number or 'nan'
        parsed = values.astype(np.float64)
    except ValueError:
        parsed = None
    if parsed is not None:
        if np.isinf(parsed).any():
            i = int(np.argmax(np.isinf(parsed)))
            raise AVPDataError(
                f"column '{header}' has a non-finite value '{values[i].strip()[:30]}' "
                f"on line {lines[i]}",
                name,
            )
        if column in NO_EMPTY and np.isnan(parsed).any():
            i = int(np.argmax(np.isnan(parsed)))
            raise AVPDataError(f"column '{header}' has an empty value on line {lines[i]}", name)
        return parsed
    stripped = np.char.strip(values.astype(str))
    parsed = pd.to_numeric(pd.Series(stripped), errors="coerce").to_numpy(dtype=float)
    # An empty cell or a literal 'nan' (what the real files write) is a missing reading.
    missing = (stripped == "") | (np.char.lower(stripped) == "nan")
    bad = np.isnan(parsed) & ~missing
    if bad.any():
        i = int(np.argmax(bad))
        raise AVPDataError(
            f"column '{header}' has a non-numeric value '{stripped[i][:30]}' on line {lines[i]}",
            name,
        )
    if np.isinf(parsed).any():
        i = int(np.argmax(np.isinf(parsed)))
        raise AVPDataError(
            f"column '{header}' has a non-finite value '{stripped[i][:30]}' on line {lines[i]}",
            name,
        )
    if column in NO_EMPTY and missing.any():
        i = int(np.argmax(missing))
        raise AVPDataError(f"column '{header}' has an empty value on line {lines[i]}", name)
    return parsed


def segment_runs(t: np.ndarray, gap_factor: float = GAP_FACTOR) -> np.ndarray:
    """Contiguous-segment ids from timestamps.

    A new run starts where the time step exceeds ``gap_factor`` times the
    median step (the real subset-2 file has four gaps of 9-21 s at a median
    step of 1.7 ms, so five runs).

    Parameters
    ----------
    t : array_like
        Timestamps [s], non-decreasing.
    gap_factor : float
        Multiple of the median step [-] above which a step is a gap.

    Returns
    -------
    numpy.ndarray
        Run id per sample (int, 0, 1, ...).
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return np.zeros(t.size, dtype=int)
    dt = np.diff(t)
    positive = dt[dt > 0]
    median = float(np.median(positive)) if positive.size else 0.0
    gaps = dt > gap_factor * median if median > 0 else np.zeros(dt.size, bool)
    return np.concatenate([[0], np.cumsum(gaps)]).astype(int)


def read_log(
    source: Any,
    name: str | None = None,
    *,
    max_bytes: int = MAX_BYTES,
    gap_factor: float = GAP_FACTOR,
) -> pd.DataFrame:
    """Read one AVP log into canonical columns.

    Parameters
    ----------
    source : str, path, bytes or binary file object
        A CSV file, plain or gzip-compressed, with the real AVP header, the
        paper's Table I names or the canonical names, in any column order.
    name : str, optional
        Name used in messages (default: the file name).
    max_bytes : int
        Size limit [bytes], checked before and after decompression.
    gap_factor : float
        See :func:`segment_runs`.

    Returns
    -------
    pandas.DataFrame
        Canonical columns (float; ``armed``, ``label`` as given, 0/1), extra
        columns kept under their own names, and ``run``. ``df.attrs`` holds
        ``source`` (name), ``sha256``, ``bytes``, ``extra_columns``,
        ``ignored_columns`` (header -> why: a non-numeric column outside the
        AVP schema is left out, never an error) and ``header`` (the file's
        header as written).

    Raises
    ------
    AVPDataError
        One line naming the file and the problem.
    """
    data, name = _read_bytes(source, name, max_bytes)
    digest = hashlib.sha256(data).hexdigest()
    text = _decode(data, name, max_bytes)
    header, data_lines, lines, quoted = _split_rows(text, name)
    mapping = _map_header(header, name)
    columns = _fast_numbers(text, header, mapping, lines, name)
    ignored: dict[str, str] = {}
    if columns is None:  # something did not parse: find it, with its line, the slow way
        table = np.array(_fields(data_lines, quoted), dtype=str)
        columns = {}
        known = set(schema.UNITS)
        for j, h in enumerate(header):
            try:
                columns[mapping[h]] = _to_numbers(table[:, j], mapping[h], h, lines, name)
            except AVPDataError as exc:
                # A column of the AVP schema must be numbers; any other column (a
                # comment, a tag) is left out of the analysis, with a note in the audit.
                if mapping[h] in known or "non-numeric" not in str(exc):
                    raise
                ignored[h] = str(exc).split(": ", 1)[-1]
    t = columns["t"]
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise AVPDataError(
            f"timestamps go backwards on line {lines[i]} ({t[i]:g} s after {t[i - 1]:g} s)", name
        )
    for flag in ("armed", "label", "laser"):
        if flag in columns:
            values = columns[flag]
            wrong = ~np.isnan(values) & ~np.isin(values, (0.0, 1.0))
            if wrong.any():
                i = int(np.argmax(wrong))
                raise AVPDataError(
                    f"column '{_header_of(mapping, flag)}' must be 0 or 1, "
                    f"found {values[i]:g} on line {lines[i]}",
                    name,
                )
    order = [c for c in schema.CANONICAL if c in columns]
    extras = [c for c in columns if c not in schema.CANONICAL]
    frame = pd.DataFrame({c: columns[c] for c in order + extras})
    for flag in ("armed", "label", "laser"):
        if flag in frame and not frame[flag].isna().any():
            frame[flag] = frame[flag].astype("int8")
    frame["run"] = segment_runs(t, gap_factor)
    frame.attrs.update(
        source=name,
        sha256=digest,
        bytes=len(data),
        extra_columns=extras,
        ignored_columns=ignored,
        header=header,
    )
    return frame


def _header_of(mapping: Mapping[str, str], canon: str) -> str:
    return next(h for h, c in mapping.items() if c == canon)


# --------------------------------------------------------------------------- dataset


LABELS = {"normal": 0, "attack": 1}


def _as_label(label: int | str | None, name: str) -> int | None:
    if label is None:
        return None
    if isinstance(label, str):
        if label.lower() not in LABELS:
            raise AVPDataError(f"label must be 'normal' or 'attack', not '{label}'", name)
        return LABELS[label.lower()]
    if label not in (0, 1):
        raise AVPDataError(f"label must be 0 (normal) or 1 (attack), not {label!r}", name)
    return int(label)


@dataclass(frozen=True)
class Subset:
    """One named log with its label and provenance.

    Attributes
    ----------
    name : str
        Subset name, unique in a :class:`Dataset` (default: the file name).
    frame : pandas.DataFrame
        Canonical columns, extras, ``run`` and ``label`` (per row).
    label : int
        Subset-level label (0 normal, 1 attack).
    provenance : dict
        ``source`` (file name), ``sha256``, ``bytes``, ``origin`` ('real',
        'simulated' or 'uploaded'), and for simulated data the generator.
    """

    name: str
    frame: pd.DataFrame = field(repr=False)
    label: int
    provenance: dict = field(default_factory=dict)

    @property
    def rows(self) -> int:
        """Number of samples."""
        return len(self.frame)

    @property
    def extra_columns(self) -> list[str]:
        """Columns beyond the canonical ones (kept, reported)."""
        return list(self.frame.attrs.get("extra_columns", []))

    @property
    def simulated(self) -> bool:
        """Whether the subset carries simulator ground truth (``laser``)."""
        return "laser" in self.frame.columns


def make_subset(
    frame: pd.DataFrame, name: str, label: int | str | None = None, provenance: dict | None = None
) -> Subset:
    """Wrap a frame from :func:`read_log` into a :class:`Subset`, settling its label.

    The label comes from ``label`` when given, else from the file's
    ``DataType`` column, which must then be constant; when both are present
    they must agree.
    """
    wanted = _as_label(label, name)
    if "label" in frame:
        file_labels = np.unique(frame["label"].to_numpy())
        if wanted is None:
            if file_labels.size != 1:
                raise AVPDataError(
                    "DataType varies within the file; say whether the subset is normal or attack",
                    name,
                )
            wanted = int(file_labels[0])
        elif not np.all(file_labels == wanted):
            found = ", ".join(str(int(v)) for v in file_labels)
            raise AVPDataError(
                f"DataType in the file is {found} but the subset was assigned "
                f"{'attack' if wanted else 'normal'} ({wanted})",
                name,
            )
    elif wanted is None:
        raise AVPDataError(
            "has no DataType column: say whether the file is normal or attack data", name
        )
    frame = frame.copy()
    frame["label"] = np.int8(wanted)
    origin = "simulated" if "laser" in frame.columns else "real"
    prov = {
        "source": frame.attrs.get("source", name),
        "sha256": frame.attrs.get("sha256"),
        "bytes": frame.attrs.get("bytes"),
        "origin": origin,
    }
    prov.update(provenance or {})
    return Subset(name=name, frame=frame, label=wanted, provenance=prov)


def read_subset(
    source: Any,
    label: int | str | None = None,
    name: str | None = None,
    provenance: dict | None = None,
    **kwargs: Any,
) -> Subset:
    """Read a file into a :class:`Subset` (see :func:`read_log`, :func:`make_subset`)."""
    frame = read_log(source, name=name, **kwargs)
    return make_subset(frame, name or frame.attrs["source"], label, provenance)


@dataclass(frozen=True)
class Dataset:
    """Named subsets of normal and attack data. Immutable: adding returns a new one.

    Examples
    --------
    >>> ds = Dataset().load("normal.csv", label="normal").load("attack.csv")  # doctest: +SKIP
    >>> ds.frame().groupby("subset").size()  # doctest: +SKIP
    """

    subsets: tuple[Subset, ...] = ()

    def __len__(self) -> int:
        return len(self.subsets)

    def __iter__(self):
        return iter(self.subsets)

    def __getitem__(self, name: str) -> Subset:
        for s in self.subsets:
            if s.name == name:
                return s
        raise KeyError(name)

    @property
    def names(self) -> list[str]:
        """Subset names, in load order."""
        return [s.name for s in self.subsets]

    @property
    def rows(self) -> int:
        """Total number of samples."""
        return sum(s.rows for s in self.subsets)

    def add(self, subset: Subset, replace: bool = True) -> Dataset:
        """A new dataset with ``subset`` added (replacing one of the same name)."""
        kept = tuple(s for s in self.subsets if s.name != subset.name)
        if not replace and len(kept) != len(self.subsets):
            raise AVPDataError("a subset of that name is already loaded", subset.name)
        return Dataset(kept + (subset,))

    def remove(self, name: str) -> Dataset:
        """A new dataset without the subset ``name``."""
        return Dataset(tuple(s for s in self.subsets if s.name != name))

    def load(
        self, source: Any, label: int | str | None = None, name: str | None = None, **kw
    ) -> Dataset:
        """Read a file and return a new dataset with it added; ``self`` never changes."""
        return self.add(read_subset(source, label=label, name=name, **kw))

    @property
    def origins(self) -> set[str]:
        """Origins of the subsets ('real', 'simulated', 'uploaded')."""
        return {s.provenance.get("origin", "real") for s in self.subsets}

    @property
    def mixed(self) -> bool:
        """True when real and simulated subsets are mixed (a classifier may learn the source)."""
        return {"real", "simulated"} <= self.origins

    def check_trainable(self) -> None:
        """Raise unless there is at least one normal and one attack subset."""
        labels = {s.label for s in self.subsets}
        if labels != {0, 1}:
            have = "no data" if not labels else ("only attack" if labels == {1} else "only normal")
            raise AVPDataError(f"training needs normal and attack data; loaded: {have}", "dataset")

    def frame(self) -> pd.DataFrame:
        """All subsets in one frame, with ``subset`` and a dataset-wide ``run`` id.

        Columns present in only some subsets (simulator extras) are NaN
        elsewhere. Row order is subset order, then time.
        """
        if not self.subsets:
            return pd.DataFrame(columns=[*schema.CANONICAL, "run", "subset"])
        parts, offset = [], 0
        for s in self.subsets:
            part = s.frame.copy()
            part["run"] = part["run"].to_numpy() + offset
            offset = int(part["run"].max()) + 1
            part["subset"] = s.name
            parts.append(part)
        out = pd.concat(parts, ignore_index=True)
        out["subset"] = out["subset"].astype("category")
        return out

    def fingerprint(self) -> str:
        """Hash of the subsets' names, labels and contents (cache key)."""
        h = hashlib.sha256()
        for s in self.subsets:
            h.update(f"{s.name}|{s.label}|".encode())
            sha = s.provenance.get("sha256")
            if sha:
                h.update(sha.encode())
            else:
                h.update(pd.util.hash_pandas_object(s.frame, index=False).to_numpy().tobytes())
        return h.hexdigest()[:16]


# --------------------------------------------------------------------------- bundled data


#: Bundled simulated files, by subset name -> (file name, label).
BUNDLED = {
    "sim-normal": ("sim-normal.csv.gz", 0),
    "sim-attack-1": ("sim-attack-1.csv.gz", 1),
    "sim-attack-2": ("sim-attack-2.csv.gz", 1),
}


def data_dir() -> Path:
    """Folder of the bundled dataset.

    ``$AVPVIZ_DATA`` when set; else ``data/`` beside the package (a source
    checkout or editable install); else ``./data``.
    """
    env = os.environ.get("AVPVIZ_DATA")
    if env:
        return Path(env)
    beside = Path(__file__).resolve().parents[1] / "data"
    return beside if beside.is_dir() else Path.cwd() / "data"


def bundled_dataset(directory: str | os.PathLike | None = None) -> Dataset:
    """The default dataset: the simulated QCar subsets shipped in ``data/``.

    Read once per process while the files are unchanged (size, time and inode of each):
    a :class:`Dataset` is immutable, so every caller can share one. Kernels forked from
    the server's fork parent find it read already.
    """
    directory = Path(directory) if directory else data_dir()
    paths = [directory / file for file, _ in BUNDLED.values()]
    key = (str(directory), _utils.files_stamp(paths))
    if _BUNDLED_READ.get("key") != key:
        _BUNDLED_READ.clear()
        _BUNDLED_READ.update(key=key, dataset=_read_bundled(directory))
    return _BUNDLED_READ["dataset"]


# The last bundled dataset read, with the stamp of its files (one entry: the app reads one).
_BUNDLED_READ: dict = {}


def _read_bundled(directory: Path) -> Dataset:
    ds = Dataset()
    for name, (file, label) in BUNDLED.items():
        path = directory / file
        if not path.is_file():
            raise AVPDataError(
                f"bundled file {file} not found in {directory} (regenerate: avpviz simulate --out data)",
                name,
            )
        ds = ds.add(read_subset(path, label=label, name=name, provenance={"origin": "simulated"}))
    return ds


# --------------------------------------------------------------------------- audit


def _share(mask: np.ndarray, valid: np.ndarray) -> float:
    n = int(valid.sum())
    return float((mask & valid).sum() / n) if n else float("nan")


def derived_findings(
    frame: pd.DataFrame, rtol: float = 1e-3, atol: float = 1e-5, r_atol: float = 1e-4
) -> dict:
    """Test whether the lateral states are computed from speed and steering.

    Checks, on the share of rows where each holds (within ``atol + rtol|x|``):

    - ``v_y = |v_x tan(delta)|``
    - ``psi = atan(v_x tan(delta))``
    - ``r = k (psi[k] - psi[k-1])`` with ``k`` fitted by least squares within
      runs (the real files use a fixed ``k`` of about 602.41 1/s, i.e. a
      fixed dt, which gives spikes of several hundred rad/s). Checked within
      ``r_atol`` [rad/s], since the files print the yaw angle rounded.

    Returns
    -------
    dict
        ``vy_formula_share``, ``psi_formula_share``, ``r_diff_share``,
        ``r_diff_k`` [1/s], ``median_rate`` [Hz] for comparison,
        ``moving_rows`` (rows with ``|v_x tan(delta)| > atol``, where the
        identities say something), and ``computed`` (True when all three hold on
        at least 99 % of rows and some rows move).
    """
    v_x = frame["v_x"].to_numpy(float)
    delta = frame["delta"].to_numpy(float)
    v_y = frame["v_y"].to_numpy(float)
    psi = frame["psi"].to_numpy(float)
    r = frame["r"].to_numpy(float)
    valid = np.isfinite(v_x) & np.isfinite(delta)
    vx_tan = v_x * np.tan(delta)

    def close(a, b, atol=atol):
        return np.abs(a - b) <= atol + rtol * np.abs(b)

    vy_share = _share(close(v_y, np.abs(vx_tan)), valid & np.isfinite(v_y))
    psi_share = _share(close(psi, np.arctan(vx_tan)), valid & np.isfinite(psi))
    run = frame["run"].to_numpy() if "run" in frame else np.zeros(len(frame), int)
    dpsi = np.diff(psi, prepend=np.nan)
    same_run = np.concatenate([[False], run[1:] == run[:-1]])
    use = same_run & np.isfinite(dpsi) & np.isfinite(r)
    denom = float(np.sum(dpsi[use] ** 2))
    if denom > 0:
        k = float(np.sum(r[use] * dpsi[use]) / denom)
        r_share = _share(close(r, k * dpsi, r_atol), use)
    else:  # psi never changes (a parked car): r = k diff(psi) holds for any k where r = 0
        k = float("nan")
        r_share = _share(np.abs(r) <= r_atol, use)
    dt = np.diff(frame["t"].to_numpy(float))
    dt = dt[same_run[1:] & (dt > 0)]
    rate = float(1.0 / np.median(dt)) if dt.size else float("nan")
    shares = [vy_share, psi_share, r_share]
    # With every speed 0 the identities reduce to v_y = psi = r = 0: they hold whether the
    # states are computed or sensed, so they cannot tell which.
    moving = valid & (np.abs(vx_tan) > atol)
    return {
        "moving_rows": int(moving.sum()),
        "vy_formula_share": vy_share,
        "psi_formula_share": psi_share,
        "r_diff_share": r_share,
        "r_diff_k": k,
        "median_rate": rate,
        "computed": bool(all(np.isfinite(s) and s >= 0.99 for s in shares) and moving.any()),
    }


@_utils.memo_on_identity()
def audit(frame: pd.DataFrame, name: str | None = None) -> dict:
    """Audit one log: size, timing, runs, empty and zero readings, labels, derived columns.

    Parameters
    ----------
    frame : pandas.DataFrame
        From :func:`read_log` (or a subset's frame).
    name : str, optional
        Name for the report (default: ``frame.attrs['source']``).

    Returns
    -------
    dict
        JSON-serialisable report: ``name``, ``sha256``, ``rows``, ``columns``,
        ``extra_columns``, ``ignored_columns`` (non-numeric columns outside the
        AVP schema, left out: header -> why), ``duration_s`` (sum within runs), ``span_s``
        (first to last timestamp), ``median_dt_s``, ``median_rate_hz``,
        ``runs`` (count), ``run_rows`` (per run), ``gaps_s``, ``empty`` and
        ``zero`` (counts per column), ``labels`` (counts), ``derived``
        (:func:`derived_findings`).
    """
    t = frame["t"].to_numpy(float)
    run = frame["run"].to_numpy() if "run" in frame else segment_runs(t)
    dt = np.diff(t)
    within = run[1:] == run[:-1]
    step = dt[within & (dt > 0)]
    median_dt = float(np.median(step)) if step.size else float("nan")
    gaps = dt[~within]
    data_cols = [c for c in frame.columns if c not in schema.DERIVED]
    labels: dict[str, int] = {}
    if "label" in frame:
        values, counts = np.unique(frame["label"].to_numpy(), return_counts=True)
        labels = {str(int(v)): int(c) for v, c in zip(values, counts, strict=True)}
    _, run_rows = np.unique(run, return_counts=True)
    return {
        "name": name or frame.attrs.get("source", "<data>"),
        "sha256": frame.attrs.get("sha256"),
        "rows": len(frame),
        "columns": data_cols,
        "extra_columns": list(frame.attrs.get("extra_columns", [])),
        "ignored_columns": dict(frame.attrs.get("ignored_columns", {})),
        "duration_s": float(dt[within].sum()),
        "span_s": float(t[-1] - t[0]) if t.size else 0.0,
        "median_dt_s": median_dt,
        "median_rate_hz": float(1.0 / median_dt) if median_dt > 0 else float("nan"),
        "runs": int(run_rows.size),
        "run_rows": [int(n) for n in run_rows],
        "gaps_s": [float(g) for g in gaps],
        "empty": {c: int(frame[c].isna().sum()) for c in data_cols},
        "zero": {c: int((frame[c] == 0).sum()) for c in data_cols},
        "labels": labels,
        "derived": derived_findings(frame),
    }


def audit_files(paths: Iterable[Any]) -> list[dict]:
    """:func:`audit` of each file (raises on the first bad one)."""
    return [audit(read_log(p)) for p in paths]


def format_audit(report: dict) -> str:
    """Human-readable text of an :func:`audit` report."""
    d = report["derived"]
    rows = report["rows"]
    lines = [
        f"{report['name']}",
        f"  rows            {rows:,}",
        f"  duration        {report['duration_s']:.1f} s in {report['runs']} run(s) "
        f"(span {report['span_s']:.1f} s)",
        f"  sampling        {report['median_rate_hz']:.0f} Hz (median dt {report['median_dt_s'] * 1e3:.2f} ms)",
        f"  run rows        {', '.join(f'{n:,}' for n in report['run_rows'])}",
    ]
    if report["gaps_s"]:
        lines.append(f"  gaps            {', '.join(f'{g:.1f} s' for g in report['gaps_s'])}")
    labels = ", ".join(
        f"{'attack' if k == '1' else 'normal'} {v:,}" for k, v in report["labels"].items()
    )
    lines.append(f"  labels          {labels or '(none in file)'}")
    if report["extra_columns"]:
        lines.append(f"  extra columns   {', '.join(report['extra_columns'])}")
    for col, why in report.get("ignored_columns", {}).items():
        lines.append(f"  ignored column  {col}, left out of the analysis: {why}")
    lines.append("  column          empty     zero")
    for c in report["columns"]:
        e, z = report["empty"][c], report["zero"][c]
        lines.append(f"  {c:<14}{e:>7,} {z:>8,}  ({(e + z) / rows:.0%} empty or zero)")
    lines += [
        "  derived columns (are the lateral states sensed or computed?)",
        f"    v_y = |v_x tan(delta)|      holds on {d['vy_formula_share']:.2%} of rows",
        f"    psi = atan(v_x tan(delta))  holds on {d['psi_formula_share']:.2%} of rows",
        f"    r = k diff(psi)             holds on {d['r_diff_share']:.2%} of rows, k = {d['r_diff_k']:.2f} 1/s "
        f"(median rate {d['median_rate']:.1f} Hz)",
        "    => lateral speed, yaw angle and yaw rate are "
        + (
            "COMPUTED from speed and steering, not sensed"
            if d["computed"]
            else (
                "all 0 with every speed 0: the identities hold trivially, so this file "
                "cannot tell computed from sensed states"
                if d.get("moving_rows", 1) == 0
                else "not simply computed"
            )
        ),
    ]
    return "\n".join(lines)


#: Speed below which a row counts as standing still [m/s] (the simulated encoder never
#: reads exactly 0; the real parked file does).
STILL_SPEED = 0.05
#: Share of still rows above which an attack subset is the parked-car scenario [-].
PARKED_SHARE = 0.9


def scenario_kinds(frame: pd.DataFrame) -> dict[str, str]:
    """What each subset records, read from its rows: ``"normal"``, ``"moving"`` or ``"parked"``.

    A normal subset (label 0) is ``"normal"``; an attack subset is ``"parked"``
    when the car stands still (``|v_x| <`` :data:`STILL_SPEED`) on more than
    :data:`PARKED_SHARE` of its rows, else ``"moving"`` (the laser on a moving
    car). Works the same on real, simulated and uploaded subsets.

    Parameters
    ----------
    frame : pandas.DataFrame
        Canonical columns with ``label``, ``v_x`` and (optionally) ``subset``.

    Returns
    -------
    dict of str -> str
        Subset name -> kind, in the order moving, parked, normal (names sorted
        within a kind).
    """
    if "label" not in frame or "v_x" not in frame:
        raise AVPDataError("scenarios need the 'label' and 'v_x' columns", "scenarios")
    sub = frame["subset"].astype(str) if "subset" in frame else pd.Series("data", index=frame.index)
    kinds = {}
    for name, part in frame.groupby(sub.to_numpy(), sort=True):
        if (part["label"] == 0).all():
            kinds[str(name)] = "normal"
            continue
        still = float(np.mean(np.abs(part["v_x"].to_numpy(float)) < STILL_SPEED))
        kinds[str(name)] = "parked" if still > PARKED_SHARE else "moving"
    rank = {"moving": 0, "parked": 1, "normal": 2}
    return dict(sorted(kinds.items(), key=lambda kv: (rank[kv[1]], kv[0])))


def moving_car_only(data: Dataset) -> Dataset:
    """The normal subsets and the moving-car attack subsets only (:func:`scenario_kinds`).

    The paper's question asked of the attack that matters: the laser on a car
    that drives. Without the parked car, no column that is simply 0 when the
    car stands can stand in for the camera.

    Raises
    ------
    AVPDataError
        No moving-car attack subset or no normal subset loaded.
    """
    kinds = scenario_kinds(data.frame())
    keep = [n for n, k in kinds.items() if k in ("moving", "normal")]
    if "moving" not in kinds.values():
        raise AVPDataError("no attack subset of a moving car is loaded", "moving-only")
    if "normal" not in kinds.values():
        raise AVPDataError("no normal subset is loaded", "moving-only")
    return Dataset(tuple(s for s in data if s.name in keep))


def behaviour_note(
    frame: pd.DataFrame, rmse: Mapping[str, Mapping[str, float]], convention: str
) -> str:
    """What the behaviour panel's RMSE table can and cannot show on these rows, in words.

    Parameters
    ----------
    frame : pandas.DataFrame
        The rows behind the table (canonical columns).
    rmse : dict
        ``signal -> {"model", "previous", "zero"}`` one-step RMSE of the model,
        of the previous-sample baseline and of the zero predictor, for
        ``"v_y"`` [m/s] and ``"r"`` [rad/s].
    convention : str
        The model's matrices (``"textbook"`` couples ``v_y`` to ``-v_x r``).

    Returns
    -------
    str
        One or more sentences, computed from ``frame`` (:func:`derived_findings`) and ``rmse``.
    """
    d = derived_findings(frame)
    parts = []
    for sig, unit in (("v_y", "m/s"), ("r", "rad/s")):
        e = rmse.get(sig, {})
        m, p, z = (float(e.get(k, math.nan)) for k in ("model", "previous", "zero"))
        if not all(math.isfinite(v) for v in (m, p, z)):
            continue
        best = min((("the model", m), ("the previous sample", p), ("0", z)), key=lambda kv: kv[1])
        parts.append(
            f"{sig}: model {m:.4g}, previous sample {p:.4g}, predicting 0 {z:.4g} {unit}, "
            f"best {best[0]}"
        )
    text = "One-step RMSE here: " + "; ".join(parts) + "." if parts else ""
    if d["computed"]:
        text += (
            f" The audit finds the lateral states computed, not sensed, on these rows "
            f"(LateralSpeed = |v_x tan(delta)| on {d['vy_formula_share']:.1%}, YawAngle = "
            f"atan(v_x tan(delta)) on {d['psi_formula_share']:.1%}, YawRate = "
            f"{d['r_diff_k']:.2f} x the yaw angle's step on {d['r_diff_share']:.1%}): this panel "
            "cannot validate a dynamics model on them, since what it is compared with is a "
            "formula of speed and steering."
        )
        e = rmse.get("v_y", {})
        if convention == "textbook" and float(e.get("model", 0)) > float(e.get("previous", 0)):
            text += (
                " The textbook v_y is worse than the previous sample because its -v_x r term is "
                "fed the logged yaw rate, whose spikes are that factor times a step of a "
                "computed angle."
            )
    elif d["moving_rows"]:
        text += " The audit does not find the lateral states computed from speed and steering here."
    return text.strip()
