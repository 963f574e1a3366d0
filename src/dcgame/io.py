"""Output at the edge: atomic writers for tidy tables (CSV, Parquet) and JSON manifests.

Every writer writes to a temporary name in the destination folder and then renames it with
:func:`os.replace`, which is atomic on POSIX: a reader (or a later run) sees either the old file
or the complete new one, never a half-written file under the final name. On error the temporary
file is removed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
import pandas as pd

from .errors import DcgameError

__all__ = [
    "prepare_output_dir",
    "atomic_open",
    "atomic_write_with",
    "write_csv",
    "read_csv",
    "write_json",
    "write_parquet",
    "to_jsonable",
    "package_versions",
]


def prepare_output_dir(path: str | os.PathLike[str], *, option: str = "--out") -> Path:
    """Create (if needed) and check an output folder before any work is done.

    The folder is created with its parents, then a probe file is created and removed in it, so
    that "not writable" is decided by the file system itself (``os.access`` is unreliable for
    root and for network file systems).

    Parameters
    ----------
    path : path-like
        The output folder.
    option : str
        The option name used in error messages (the CLI's ``--out``).

    Returns
    -------
    Path
        The folder.

    Raises
    ------
    DcgameError
        If the path is empty, an existing file, lies under a file, cannot be created or is not
        writable.
    """
    if not os.fspath(path).strip():
        raise DcgameError(f"{option}: expected a folder name, got an empty string")
    folder = Path(path)
    shown = repr(str(folder))
    try:
        if folder.is_symlink() and not folder.exists():
            target = os.readlink(folder)
            raise DcgameError(f"{option}: {shown} is a symbolic link to {target!r}, which does not exist")
        if folder.exists() and not folder.is_dir():
            raise DcgameError(f"{option}: {shown} is a file, expected a folder")
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise DcgameError(f"{option}: cannot create folder {shown}: a parent is a file") from None
    except OSError as exc:
        raise DcgameError(f"{option}: cannot create folder {shown} ({exc.strerror})") from None
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".dcgame-probe-", delete=True):
            pass
    except OSError as exc:
        raise DcgameError(f"{option}: folder {str(folder)!r} is not writable ({exc.strerror})") from None
    return folder


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success flush, fsync and rename it to ``path``.

    On an exception inside the block the temporary file is deleted and ``path`` is untouched.
    """
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def atomic_write_with(path: Path, writer: Callable[[str], None]) -> None:
    """Run ``writer(tmp_path)`` (a library that opens the file itself), then rename atomically."""
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        writer(tmp_name)
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def write_csv(frame: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write a tidy table as CSV, atomically, at full float precision.

    Floats are written by Python's shortest round-trip repr (read back with :func:`read_csv`
    they are bit-identical); NaN, None and pandas' ``<NA>``
    (for example ``H`` of a fixed schedule) are empty fields; booleans are ``True``/``False``.

    The bytes are those of ``frame.to_csv(index=False, na_rep="", lineterminator="\n")``.
    Tables of plain columns (float64, integers, bool, text that needs no quoting) take a faster
    path (:func:`_csv_fields`) that formats each distinct value once; any other table is
    written by pandas itself.
    """
    target = Path(path)
    columns = _csv_fields(frame)
    with atomic_open(target, "w", newline="", encoding="utf-8") as handle:
        if columns is None:
            frame.to_csv(handle, index=False, na_rep="", lineterminator="\n")
        else:
            handle.write(",".join(frame.columns) + "\n")
            for start in range(0, len(frame), _CSV_BLOCK_ROWS):
                block = [column[start : start + _CSV_BLOCK_ROWS] for column in columns]
                handle.write("".join(line + "\n" for line in map(",".join, zip(*block))))
    return target


_CSV_BLOCK_ROWS = 65536  # rows joined into one string at a time (bounds the memory of a large table)
_CSV_SPECIAL = frozenset(',"\r\n')  # a field holding one of these is quoted by the csv module


def _plain_text(text: Any) -> bool:
    return isinstance(text, str) and not _CSV_SPECIAL.intersection(text)


def _csv_fields(frame: pd.DataFrame) -> list[list[str]] | None:
    """Each column's CSV fields as pandas' ``to_csv`` writes them, or ``None`` where not plain.

    Plain: at least two columns (a lone empty field is quoted), text column names, and columns
    of numpy float64 (``repr``, NaN empty), integers (``str``), bool (``True``/``False``), the
    nullable integers and booleans (``<NA>`` empty) or text whose values need no quoting
    (missing values empty). A column's distinct values are
    formatted once, by bit pattern (so 0.0 and -0.0 stay apart), when they are few.
    """
    if frame.shape[1] < 2 or not all(_plain_text(name) for name in frame.columns):
        return None
    fields = []
    for _, column in frame.items():
        dtype = column.dtype
        if isinstance(dtype, np.dtype) and dtype.kind in "fiub":
            if dtype.kind == "f" and dtype != np.float64:  # float32's repr is not its double's
                return None
            values = column.to_numpy()
            text = (lambda v: "" if v != v else repr(v)) if dtype.kind == "f" else str
            fields.append(_formatted(values, text))
        elif isinstance(dtype, pd.api.extensions.ExtensionDtype) and dtype.kind in "iub":
            # pandas' nullable integers and booleans: their values as numpy's, <NA> empty
            missing = column.isna().to_numpy()
            values = column.to_numpy(dtype=dtype.numpy_dtype, na_value=dtype.numpy_dtype.type(0))
            strings = _formatted(values, str)
            for i in np.flatnonzero(missing).tolist():
                strings[i] = ""
            fields.append(strings)
        elif (isinstance(dtype, np.dtype) and dtype.kind == "O") or isinstance(dtype, pd.StringDtype):
            values = column.to_numpy(dtype=object, na_value=None).tolist()
            uniques = set(values)
            uniques.discard(None)
            if not all(_plain_text(v) for v in uniques):
                return None
            fields.append(["" if v is None else v for v in values])
        else:  # nullable integers, categoricals, dates, ...: pandas' own formatting
            return None
    return fields


def _formatted(values: np.ndarray, text: Callable[[Any], str]) -> list[str]:
    """``[text(v) for v in values]``, formatting each distinct bit pattern once when they are few."""
    if len(values) < 64:
        return [text(v) for v in values.tolist()]
    bits = values.view(f"u{values.dtype.itemsize}") if values.dtype.kind in "fb" else values
    distinct, codes = np.unique(bits, return_inverse=True)
    if 4 * len(distinct) > len(values):
        return list(map(text, values.tolist()))
    texts = [text(v) for v in distinct.view(values.dtype).tolist()]
    return list(map(texts.__getitem__, codes.ravel().tolist()))


def read_csv(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a table written by :func:`write_csv`, floats bit-exact (round-trip parsing)."""
    if int(pd.__version__.split(".")[0]) >= 3:  # round-trip parsing is the default (and the only) one
        return pd.read_csv(path)
    return pd.read_csv(path, float_precision="round_trip")


def write_parquet(frame: pd.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write a (large) tidy table as Parquet (pyarrow, zstd), atomically."""
    target = Path(path)
    atomic_write_with(target, lambda tmp: frame.to_parquet(tmp, engine="pyarrow", index=False,
                                                            compression="zstd"))  # fmt: skip
    return target


def to_jsonable(value: Any) -> Any:
    """numpy arrays/scalars, tuples, paths and non-finite floats → plain JSON values.

    NaN and ±inf become ``null`` (strict JSON has no NaN).
    """
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def write_json(data: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``data`` as indented, strict JSON (see :func:`to_jsonable`), atomically."""
    target = Path(path)
    text = json.dumps(to_jsonable(data), indent=2, allow_nan=False, ensure_ascii=False)
    with atomic_open(target, "w", encoding="utf-8") as handle:
        handle.write(text + "\n")
    return target


_VERSION_OF = ("dcgame", "numpy", "scipy", "pandas", "pyarrow", "matplotlib", "numba", "tqdm",
               "threadpoolctl", "dask", "distributed")  # fmt: skip


def package_versions() -> dict[str, str | None]:
    """Python's and every dependency's installed version, for manifests (None if absent)."""
    import platform
    from importlib import metadata

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _VERSION_OF:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions
