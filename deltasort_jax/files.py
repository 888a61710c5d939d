"""Output files: checked before any work, written atomically, JSON strict.

A leaf module (standard library, NumPy and pandas only; it imports nothing of the
package), so that every package -- ``model`` and ``engine`` included -- writes its
files through it:

* :func:`check_output_file` / :func:`check_output_dir` check an output path before
  anything is computed: the right kind (file or folder), a parent that is a writable
  folder, and (a file) never one of the command's inputs. Their errors are ``ValueError`` naming
  the option and the path (the CLI prints them as ``deltasort: error: ...``, exit 2).
* :func:`atomic_write` and its wrappers (text, CSV, ``.npz``, figures) write a
  temporary file in the target's folder and ``os.replace`` it: an interrupted write
  leaves the previous file or none, never a truncated one.
* :func:`json_text` is the one JSON writer: no ``NaN`` / ``Infinity`` ever (a
  non-finite number becomes ``null`` with a ``<key>_reason`` field beside it);
  :func:`read_json` reads such a file back with its numbers as computed.
* :func:`read_csv_columns` reads a CSV the tool wrote earlier, with an error naming the
  file when it is unreadable or lacks a column.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

_UMASK = os.umask(0)
os.umask(_UMASK)
# which process writes: in a run of several processes (deltasort_jax.runtime.distributed)
# only process 0 does; the others compute the same results and skip every write
_WRITER: list[Callable[[], bool]] = [lambda: True]


def set_writer(is_writer: Callable[[], bool]) -> None:
    """Make :func:`atomic_write` and its wrappers write only where ``is_writer()``."""
    _WRITER[0] = is_writer


# ---------------------------------------------------------------------------------
# atomic writers
# ---------------------------------------------------------------------------------
def atomic_write(path: str | Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    """Write ``path`` via a temporary file in the same folder and ``os.replace``.

    Args:
        path: the file to write; its parent folders are created.
        write: ``write(fh)`` writes the whole content to the open temporary file.
        mode: ``"wb"`` (bytes) or ``"w"`` (text).
    Nothing is written on a process that is not the writer (:func:`set_writer`).
    """
    if not _WRITER[0]():
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write a text file atomically (complete old or complete new content, never half)."""
    atomic_write(path, lambda fh: fh.write(text), mode="w")


def atomic_write_csv(path: str | Path, df: pd.DataFrame, float_format: str | None = "%.10g") -> None:
    """Write a DataFrame as CSV (no index, ``\\n`` line ends) atomically."""
    atomic_write_text(path, df.to_csv(index=False, float_format=float_format, lineterminator="\n"))


def atomic_savez(path: str | Path, **arrays: np.ndarray) -> None:
    """Write arrays as an ``.npz`` atomically."""
    atomic_write(path, lambda fh: np.savez(fh, **arrays))


def atomic_savefig(fig, path: str | Path, **kwargs: Any) -> None:
    """``fig.savefig`` atomically, in the format of the file's suffix (:data:`FIGURE_FORMATS`)."""
    fmt = Path(path).suffix.lstrip(".").lower()
    atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, **kwargs))


# ---------------------------------------------------------------------------------
# output paths, checked before any work
# ---------------------------------------------------------------------------------
def _same_path(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def _check_inputs(path: Path, name: str, inputs: Iterable[tuple[str, str | Path | None]]) -> None:
    for in_name, in_path in inputs:
        if in_path is not None and str(in_path) != "" and _same_path(path, Path(in_path)):
            raise ValueError(f"{name} {path} is the input {in_name}: it would be overwritten "
                             "(write to another file)")


def _existing_ancestor(path: Path, name: str) -> Path:
    """The nearest existing ancestor of ``path``: a writable folder, else an error."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{name} {path} is under the file {parent}, which is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{name} {path}: the folder {parent} is not writable")
    return parent


def check_output_file(path: str | Path | None, name: str,
                      inputs: Iterable[tuple[str, str | Path | None]] = ()) -> Path | None:
    """Check an output file path before any work (``None`` passes: no output asked).

    Args:
        path: the file to be written.
        name: the option, for errors (e.g. ``"--events"``).
        inputs: ``(option, path)`` of the command's inputs; the output may be none of them.
    Returns:
        ``Path(path)`` (None for None).
    Raises:
        ValueError: an empty path, a folder, a missing parent folder, a parent that is a
            file or not writable, an existing file that is not writable, or an input.
    """
    if path is None:
        return None
    if str(path).strip() == "":
        raise ValueError(f"{name} must be a file path, got an empty string")
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{name} must be a file, got the folder {p}")
    ancestor = _existing_ancestor(p, name)
    if ancestor != p.parent:
        raise ValueError(f"{name} {p}: the folder {p.parent} does not exist (create it first)")
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{name} {p} exists and is not writable")
    _check_inputs(p, name, inputs)
    return p


# the figure formats the tool writes (by the file's suffix)
FIGURE_FORMATS = ("png", "pdf", "svg")


def check_figure_file(path: str | Path | None, name: str,
                      inputs: Iterable[tuple[str, str | Path | None]] = ()) -> Path | None:
    """:func:`check_output_file` for a figure, whose suffix must be one of
    :data:`FIGURE_FORMATS`."""
    p = check_output_file(path, name, inputs)
    if p is not None and p.suffix.lstrip(".").lower() not in FIGURE_FORMATS:
        raise ValueError(f"{name} {p}: the suffix must be one of {', '.join('.' + f for f in FIGURE_FORMATS)}")
    return p


def check_output_dir(path: str | Path, name: str) -> Path:
    """Check an output folder before any work (it is created later where missing).

    Args:
        path: the folder to write into.
        name: the option, for errors (e.g. ``"out"``).
    Returns:
        ``Path(path)``.
    Raises:
        ValueError: an empty path, an existing file, a path under a file, or a nearest
            existing ancestor that is not writable.
    """
    if str(path).strip() == "":
        raise ValueError(f"{name} must be a folder path, got an empty string")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{name} must be a folder, got the file {p}")
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise ValueError(f"{name} {p}: the folder is not writable")
    else:
        _existing_ancestor(p, name)
    return p


# ---------------------------------------------------------------------------------
# strict JSON
# ---------------------------------------------------------------------------------
def _not_finite(x: Any) -> bool:
    return isinstance(x, (float, np.floating)) and not math.isfinite(float(x))


def strict(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by ``None``.

    In a dict, a key whose value was non-finite gets a ``<key>_reason`` field beside
    it (``"not finite (nan)"``, ``"... (inf)"``) unless the dict already has one.
    Lists, tuples and dicts are walked; everything else is returned as is.
    """
    if isinstance(obj, dict):
        out = {}
        for key, value in obj.items():
            if _not_finite(value):
                out[key] = None
                reason = f"{key}_reason"
                if reason not in obj:
                    out[reason] = f"not finite ({float(value)})"
            else:
                out[key] = strict(value)
        return out
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if _not_finite(obj):
        return None
    return obj


def _unstrict(obj: Any) -> Any:
    if isinstance(obj, dict):
        out = {}
        for key, value in obj.items():
            reason = obj.get(f"{key}_reason")
            if value is None and isinstance(reason, str) and reason.startswith("not finite ("):
                out[key] = float(reason[len("not finite ("):-1])
            else:
                out[key] = _unstrict(value)
        return out
    if isinstance(obj, list):
        return [math.nan if v is None else _unstrict(v) for v in obj]
    return obj


def read_json(path: str | Path) -> Any:
    """Read a JSON file the tool wrote with :func:`json_text`, its numbers as computed:
    a ``null`` with a ``not finite (...)`` reason is that float again, and a ``null``
    item of a list is NaN (the renderers format them as such).

    Raises:
        ValueError: the file is not valid JSON (the error names it).
    """
    try:
        return _unstrict(json.loads(Path(path).read_text()))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable JSON file ({exc}); rerun the study that writes it") from exc


def json_text(obj: Any, indent: int | None = 2, default: Callable[[Any], Any] | None = None,
              sort_keys: bool = False) -> str:
    """Strict JSON of ``obj`` (:func:`strict`, then ``json.dumps(..., allow_nan=False)``)."""
    return json.dumps(strict(obj), indent=indent, default=default, sort_keys=sort_keys, allow_nan=False)


# ---------------------------------------------------------------------------------
# reading back the tool's own CSVs
# ---------------------------------------------------------------------------------
def read_input_csv(path: str | Path, what: str, columns: Iterable[str]) -> pd.DataFrame:
    """Read a CSV the user gave (a layout, a plan, an event log) that must have ``columns``.

    Args:
        path: the file.
        what: what it is, for the messages (``layout``, ``plan``, ``events``).
        columns: the columns the reader needs.
    Raises:
        ValueError: naming ``what``, the file and the problem (missing, empty, not a
            CSV, unreadable, columns missing).
    """
    need = list(columns)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError as exc:
        raise ValueError(f"{what} file not found: {path}") from exc
    except pd.errors.EmptyDataError as exc:
        raise ValueError(f"{what} {path}: empty file; need the columns {need}") from exc
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {path}: not a CSV file ({exc})") from exc
    except OSError as exc:
        raise ValueError(f"{what} {path}: cannot be read ({exc.strerror})") from exc
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise ValueError(f"{what} {path}: missing columns {missing}; need {need}")
    return df


def read_csv_columns(path: str | Path, columns: Iterable[str]) -> pd.DataFrame:
    """Read a CSV that must have ``columns``; a ``ValueError`` naming the file otherwise.

    Args:
        path: the CSV (e.g. ``results/table3.csv``).
        columns: the columns the reader needs.
    Returns:
        The DataFrame.
    """
    try:
        df = pd.read_csv(path)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{path}: not a readable CSV ({exc}); rerun the study that writes it") from exc
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)} (has {', '.join(map(str, df.columns))}); "
                         "rerun the study that writes it")
    return df
