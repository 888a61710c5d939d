"""``deltasort --plugin FILE.py``: import a user's Python file before the command runs.

A plugin registers policies (``deltasort_jax.register_policy``) or planners; after it
is imported they are choices of ``simulate --policy``, strategies ``NAME:ORDER`` of the
sweeps, and policies of ``joint-report``. Every problem -- a missing file, a file that
raises, a cost function of the wrong shape -- is a ``ValueError`` naming the plugin,
so the CLI prints one ``deltasort: error:`` line and exits 2 before compiling anything.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from pathlib import Path

_LOADED: dict[Path, str] = {}  # resolved path -> sha256 of the source it was imported from


def load_plugin(path: str | Path) -> None:
    """Import the plugin file ``path`` once (again only if its content changed).

    Raises:
        ValueError: naming the plugin and the problem.
    """
    p = Path(path)
    if not p.is_file():
        what = "is a folder" if p.is_dir() else "does not exist"
        raise ValueError(f"plugin {str(path)!r} {what} (expected a Python file)")
    if p.suffix != ".py":
        raise ValueError(f"plugin {str(path)!r} must be a Python file ending in .py")
    resolved = p.resolve()
    try:
        digest = hashlib.sha256(resolved.read_bytes()).hexdigest()
    except OSError as exc:
        raise ValueError(f"plugin {str(path)!r} cannot be read: {exc}") from exc
    if _LOADED.get(resolved) == digest:
        return  # already imported in this process (e.g. main() called twice)
    if resolved in _LOADED:
        raise ValueError(f"plugin {str(path)!r} changed since it was imported in this process; "
                         "restart to load the new version")
    name = f"deltasort_plugin_{digest[:12]}_{resolved.stem}"
    spec = importlib.util.spec_from_file_location(name, resolved)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except ValueError as exc:  # a registration error names the policy already
        del sys.modules[name]
        raise ValueError(f"plugin {str(path)!r}: {exc}") from exc
    except Exception as exc:  # the user's code: one line naming what it raised
        del sys.modules[name]
        raise ValueError(f"plugin {str(path)!r} raised {type(exc).__name__}: {exc}") from exc
    _LOADED[resolved] = digest
