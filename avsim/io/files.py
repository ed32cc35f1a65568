"""Writing files: atomic replacement, deterministic CSV and JSON, checksums."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextmanager
def atomic_path(path: Path):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def safe_join(root: Path, rel, what: str, error: type[Exception] | None = None) -> Path:
    """``root / rel`` resolved, refusing anything that leaves ``root`` (absolute paths, ``..``, links):
    paths read from a dataset or a bag are untrusted. Raises ``error`` (default ConfigError) naming ``what``."""
    from ..config import ConfigError

    error = error or ConfigError
    if not isinstance(rel, str) or not rel or "\x00" in rel or Path(rel).is_absolute():
        raise error(f"{what}: expected a relative path, got {rel!r}")
    root = Path(root).resolve()
    path = (root / rel).resolve()
    if not path.is_relative_to(root) or path == root:
        raise error(f"{what}: {rel!r} leaves {root}")
    return path


def read_json(path: Path, error: type[Exception] | None = None) -> dict:
    """A JSON object from a file read from elsewhere; anything else raises ``error`` (default DatasetError)
    naming the file."""
    import json

    from ..config import DatasetError

    error = error or DatasetError
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    except ValueError as exc:
        raise error(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise error(f"{path}: expected a JSON object")
    return data


def check_output_dir(out: Path, overwrite: bool, marker: str, what: str) -> None:
    """Refuse an output folder that exists and is not empty, unless ``overwrite`` — and even then
    unless it holds ``marker`` (so that only an earlier output of the same kind is ever replaced)."""
    from ..config import ConfigError

    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder")
    if any(out.iterdir()):
        if not overwrite:
            raise ConfigError(f"{out}: exists and is not empty; pass overwrite=True (--overwrite)")
        if not (out / marker).is_file():
            raise ConfigError(f"{out}: does not look like {what} (no {marker}); refusing to replace it")


@contextmanager
def output_lock(path: Path, what: str, remove: bool = False):
    """Hold an exclusive lock on the file ``path`` while one process writes ``what``: a second writer is
    refused at once (ConfigError naming ``what``). The lock is the kernel's (flock), so a run that is
    killed, even with SIGKILL, leaves nothing stuck; the file itself stays, empty (so two runs of the
    same seed still write the same bytes) unless ``remove``. Where flock does not exist (Windows) nothing
    is locked."""
    from ..config import ConfigError

    try:
        import fcntl
    except ImportError:  # pragma: no cover
        yield
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"{what}: another avsim process is writing it; wait for it to finish (or "
                              "stop it) and run again") from None
        try:
            yield
        finally:
            if remove:  # (a writer that opened it just before may then lock a removed file: rare)
                Path(path).unlink(missing_ok=True)
    finally:
        os.close(fd)


def one_writer(export):
    """Decorate ``export(dataset_dir, out_dir, ...)`` so that one process at a time writes ``out_dir``."""
    @functools.wraps(export)
    def locked(dataset_dir, out_dir, *args, **kwargs):
        with folder_lock(Path(out_dir)):
            return export(dataset_dir, out_dir, *args, **kwargs)
    return locked


def folder_lock(out: Path, what: str | None = None):
    """:func:`output_lock` for an output folder that is replaced as a whole (exports): the lock file sits
    beside it (``.NAME.avsim-lock``) and is removed when the writer finishes."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return output_lock(out.parent / f".{out.name}.avsim-lock", what or str(out), remove=True)


def replace_dir(tmp: Path, out: Path) -> None:
    """Move the finished folder ``tmp`` onto ``out``, replacing any old ``out`` (renames only)."""
    tmp, out = Path(tmp), Path(out)
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


@contextmanager
def staged_dir(out: Path):
    """Yield a fresh hidden folder beside ``out`` to write a whole output folder into; when the block
    ends normally it replaces ``out`` (:func:`replace_dir`). Nothing half-written is ever left behind, and
    a second writer of ``out`` is refused meanwhile (:func:`folder_lock`)."""
    out = Path(out)
    with folder_lock(out):
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
        try:
            yield tmp
            replace_dir(tmp, out)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: Path, data) -> None:
    write_text(path, json.dumps(data, indent=1, sort_keys=False, default=_json_default) + "\n")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_csv(path: Path, columns: dict[str, np.ndarray], formats: dict[str, str] | None = None) -> None:
    """Columns as a CSV (:func:`write_rows`): floats as ``%.6f`` unless ``formats`` names a column's format
    (fixed decimals: the same values give the same bytes), booleans as 0/1."""
    formats = formats or {}
    cells = []
    for name, col in columns.items():
        v = np.asarray(col)
        if v.dtype.kind == "f":
            cells.append(np.char.mod(formats.get(name, "%.6f"), v))
        elif v.dtype.kind == "b":
            cells.append(v.astype(np.int8).astype(str))
        else:
            cells.append(v.astype(str))
    rows = np.stack(cells, axis=1).tolist() if cells and len(cells[0]) else []
    write_rows(path, list(columns), rows)


def write_rows(path: Path, header: list[str], rows: list[list]) -> None:
    """A CSV with a header row, written atomically — every CSV avsim writes: the csv module's dialect with
    LF line ends (a cell holding a comma, quote or line end is quoted)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    write_text(path, buf.getvalue())


def _csv_cells(path: Path) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of a CSV in the csv module's dialect (:func:`write_rows`'s, and any other's: quoted
    cells, any line ends); blank lines skipped, ([], []) for a file without any. A file that is not such
    a CSV (bad quoting, not UTF-8) is a ValueError; OSError passes through."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r]
    except csv.Error as exc:
        raise ValueError(str(exc)) from None
    return (rows[0], rows[1:]) if rows else ([], [])


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """The columns of a CSV (:func:`_csv_cells`): numbers as float, else str. A row with fewer cells than
    the header, or a file without a header, is a ValueError; OSError passes through. Callers name the file."""
    names, rows = _csv_cells(path)
    if not names:
        raise ValueError("no header row")
    for k, r in enumerate(rows):
        if len(r) < len(names):
            raise ValueError(f"row {k + 1} has {len(r)} cells, the header {len(names)}")
    out = {}
    for i, name in enumerate(names):
        vals = [r[i] for r in rows]
        try:
            out[name] = np.array(vals, dtype=float)
        except ValueError:
            out[name] = np.array(vals, dtype=str)
    return out


def read_rows(path: Path, error: type[Exception] | None = None) -> list[dict[str, str]]:
    """The rows of a CSV from elsewhere (:func:`_csv_cells`) as dicts of strings keyed by the header (a
    short row's missing cells are empty strings; an empty file has no rows); a file that
    cannot be read raises ``error`` (default DatasetError) naming it."""
    from ..config import DatasetError

    try:
        names, rows = _csv_cells(path)
    except (OSError, ValueError) as exc:
        raise (error or DatasetError)(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    return [{n: (r[i] if i < len(r) else "") for i, n in enumerate(names)} for r in rows]


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
