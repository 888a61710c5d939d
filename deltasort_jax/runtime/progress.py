"""Progress bars of the long computations (tqdm on stderr)."""

from __future__ import annotations

from tqdm.auto import tqdm

from . import distributed


def progress_bar(total: int, desc: str, enabled: bool) -> tqdm:
    """A tqdm bar over ``total`` units (disabled, but still callable, when not
    ``enabled`` or on a process other than 0 of a multi-process run); pass its ``update``
    as :func:`deltasort_jax.runtime.parallel.batch_apply`'s ``progress``. The bar
    disappears when closed."""
    return tqdm(total=total, desc=desc, disable=not enabled or not distributed.is_writer(), leave=False)
