"""Several processes on JAX's multi-controller runtime (:mod:`jax.distributed`).

``deltasort --coordinator HOST:PORT --num-processes N --process-id I COMMAND ...`` (or
``DELTASORT_COORDINATOR``, ``DELTASORT_NUM_PROCESSES``, ``DELTASORT_PROCESS_ID``) starts
process ``I`` of ``N``; ``--distributed auto`` (or ``DELTASORT_DISTRIBUTED=auto``) lets
JAX read them from the cluster's environment (SLURM, Open MPI, ...). Every process
runs the same command on the same arguments:

* :func:`cluster_spec` checks the options (``ValueError`` naming the option and the
  allowed range) before anything touches JAX; :func:`initialize` then starts
  ``jax.distributed`` -- the CLI does both first, before its plugins are imported;
* every process computes the same sequence of batches; each batch of
  :func:`deltasort_jax.runtime.parallel.batch_apply` is split over all processes'
  devices (process ``p`` computes the ``p``-th slice on its own devices) and the
  slices are gathered to every process (:func:`allgather`, one cross-process
  collective per chunk: gloo on CPUs, the backend's own on GPUs), so every process
  holds every result and takes the same next step;
* only process 0 writes files (:func:`is_writer`; also the gate of
  :mod:`deltasort_jax.files`' atomic writers), so ``--out`` and its chunk cache must
  be on a filesystem all processes share.

Failures are bounded in time, never a hang:

* a coordinator that cannot be reached (or processes that never join): after
  :data:`INIT_TIMEOUT_S` seconds (``DELTASORT_INIT_TIMEOUT_S``) the process prints
  ``deltasort: error: ...`` and exits with :data:`EXIT_LOST`;
* a process that dies: a collective with it fails at once when its connections close
  (:class:`PeerLostError`), and a watchdog thread notices a silent process after
  :data:`PEER_TIMEOUT_S` seconds (``DELTASORT_PEER_TIMEOUT_S``; each process posts a
  heartbeat to the coordinator's key-value store every :data:`HEARTBEAT_S` s). Either
  way the survivors print one ``deltasort: error: ...`` line and exit with
  :data:`EXIT_LOST`; finished sweep chunks are kept, and the same command, rerun with
  any number of processes, resumes. When process 0 (which hosts the coordination
  service) dies, JAX's client terminates the others at once with its own message (JAX
  0.10 has no usable hook to replace it), and JAX's own heartbeat (3 x the peer
  timeout) is the last resort for anything else.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
import threading
import time
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np
from jax._src import distributed as _jax_distributed  # its client: JAX has no public accessor
from jax.experimental import multihost_utils

from .. import files

ENV_COORDINATOR = "DELTASORT_COORDINATOR"
ENV_NUM_PROCESSES = "DELTASORT_NUM_PROCESSES"
ENV_PROCESS_ID = "DELTASORT_PROCESS_ID"
ENV_DISTRIBUTED = "DELTASORT_DISTRIBUTED"
ENV_INIT_TIMEOUT = "DELTASORT_INIT_TIMEOUT_S"
ENV_PEER_TIMEOUT = "DELTASORT_PEER_TIMEOUT_S"

# seconds a process waits for the coordinator and for all processes to join
INIT_TIMEOUT_S = 60
# seconds without a heartbeat after which a process counts as dead
PEER_TIMEOUT_S = 20
# seconds between two heartbeats of a process
HEARTBEAT_S = 1.0
# seconds a finishing process waits at JAX's shutdown barrier for the others
SHUTDOWN_TIMEOUT_S = 300
# exit code of a run that lost its coordinator or a process (bad input: 2, Ctrl-C: 130)
EXIT_LOST = 1
_TIMEOUT_RANGE = (1, 3600)
_KEY = "deltasort/alive/"
_HOST = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?)$")


class PeerLostError(BaseException):
    """A cross-process collective failed: a process of the run died or is unreachable.

    A ``BaseException`` (like ``KeyboardInterrupt``): the run cannot go on, so no
    ``except Exception`` of a study may swallow it; the CLI prints it and exits with
    :data:`EXIT_LOST`.
    """


@dataclasses.dataclass(frozen=True)
class ClusterSpec:
    """How this process joins a multi-process run.

    Attributes:
        coordinator: ``HOST:PORT`` of process 0's coordination service (``None``: from
            the cluster, ``auto`` only).
        num_processes: N >= 1 (``None``: from the cluster).
        process_id: this process, in [0, N) (``None``: from the cluster).
        auto: let JAX detect the missing values (SLURM, Open MPI, ...).
        init_timeout_s: seconds to wait for the coordinator and all processes.
        peer_timeout_s: seconds of silence after which a process counts as dead.
    """

    coordinator: str | None
    num_processes: int | None
    process_id: int | None
    auto: bool = False
    init_timeout_s: int = INIT_TIMEOUT_S
    peer_timeout_s: int = PEER_TIMEOUT_S


def parse_coordinator(text: str, name: str = "coordinator") -> tuple[str, int]:
    """``HOST:PORT`` (a host name, an IPv4 address or a bracketed IPv6 one; a port in
    [1, 65535]) -> ``(host, port)``; ``ValueError`` naming ``name`` otherwise."""
    host, sep, port = str(text).strip().rpartition(":")
    if not sep or not _HOST.match(host) or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{name} must be HOST:PORT (a host name or address and a port in [1, 65535]), "
                         f"got {text!r}")
    return host, int(port)


def _int(value: Any, name: str, lo: int, hi: int | None = None) -> int:
    text = str(value).strip()
    if not re.fullmatch(r"[+-]?\d+", text) or int(text) < lo or (hi is not None and int(text) > hi):
        allowed = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return int(text)


def cluster_spec(coordinator: str | None = None, num_processes: int | str | None = None,
                 process_id: int | str | None = None, distributed: str | None = None,
                 environ: Mapping[str, str] | None = None) -> ClusterSpec | None:
    """The checked multi-process options, or ``None`` for a single-process run.

    Each option falls back to its environment variable (:data:`ENV_COORDINATOR`, ...).
    Without ``auto`` the three go together (all or none); with ``distributed="auto"``
    any of them may be given and JAX detects the others.

    Raises:
        ValueError: an unparsable coordinator, ``num_processes < 1``, a process id
            outside [0, num_processes), one or two of the three without the others,
            an unknown ``distributed`` value or a bad timeout variable.
    """
    env = os.environ if environ is None else environ
    label = "--distributed" if distributed is not None else f"${ENV_DISTRIBUTED}"
    raw = distributed if distributed is not None else env.get(ENV_DISTRIBUTED, "")
    mode = str(raw).strip().lower()
    if distributed is None and mode in ("1", "true", "yes"):  # the older DELTASORT_DISTRIBUTED=1
        mode = "auto"
    if mode not in ("", "0", "false", "no", "off", "auto") or (distributed is not None and mode != "auto"):
        raise ValueError(f"{label} must be 'auto' (JAX reads the cluster's environment), got {raw!r}")
    auto = mode == "auto"
    names = {"coordinator": (coordinator, ENV_COORDINATOR), "num-processes": (num_processes, ENV_NUM_PROCESSES),
             "process-id": (process_id, ENV_PROCESS_ID)}
    given = {}
    for name, (value, var) in names.items():
        label = f"--{name}"
        if value is None and env.get(var, "").strip():
            value, label = env[var], f"${var}"
        if value is not None:
            given[name] = (label, value)
    if not given and not auto:
        return None
    if not auto and len(given) < 3:
        missing = [f"--{n}" for n in names if n not in given]
        have = [given[n][0] for n in names if n in given]
        raise ValueError(f"{' and '.join(have)} given without {' and '.join(missing)}: the coordinator, the "
                         "number of processes and the process id go together (or use --distributed auto)")
    coord = n_proc = pid = None
    if "coordinator" in given:
        label, value = given["coordinator"]
        parse_coordinator(value, label)
        coord = str(value).strip()
    if "num-processes" in given:
        label, value = given["num-processes"]
        n_proc = _int(value, label, 1)
    if "process-id" in given:
        label, value = given["process-id"]
        pid = _int(value, label, -2**63)
        if pid < 0 or (n_proc is not None and pid >= n_proc):
            allowed = ">= 0" if n_proc is None else f"in [0, {n_proc}) for {n_proc} processes"
            raise ValueError(f"{label} must be an integer {allowed}, got {value!r}")
    timeouts = [_int(env.get(var, default), f"${var}", *_TIMEOUT_RANGE) if env.get(var, "").strip() else default
                for var, default in ((ENV_INIT_TIMEOUT, INIT_TIMEOUT_S), (ENV_PEER_TIMEOUT, PEER_TIMEOUT_S))]
    return ClusterSpec(coord, n_proc, pid, auto, *timeouts)


# ---------------------------------------------------------------------------------
# start-up
# ---------------------------------------------------------------------------------
_STATE: dict[str, Any] = {}  # spec, stop event, watchdog thread of this process's run


def abort(message: str) -> None:
    """Print ``deltasort: error: MESSAGE`` and end this process now with :data:`EXIT_LOST`.

    ``os._exit``: a run that lost a process cannot shut ``jax.distributed`` down
    cleanly (its shutdown barrier would wait for the dead process, then abort).
    Every file is written atomically, so nothing is left half-written.
    """
    try:
        sys.stdout.flush()
    except Exception:  # a closed stdout must not keep the message from stderr
        pass
    print(f"deltasort: error: {message}", file=sys.stderr, flush=True)
    os._exit(EXIT_LOST)


def exit_now(code: int) -> None:
    """End this process of a multi-process run with ``code`` after a failure, skipping
    JAX's shutdown barrier (it would wait for the other processes, then abort)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed stream: nothing more to say
            pass
    os._exit(code)


def set_cpu_collectives() -> str | None:
    """Choose gloo for cross-process collectives of the CPU backend, before it starts.

    JAX 0.4.x-0.5 had a boolean ``jax_cpu_enable_gloo_collectives``; later versions
    (0.10 here) the enum ``jax_cpu_collectives_implementation`` (gloo by default,
    set explicitly all the same). Returns the option set, or None if neither exists.
    """
    for option, value in (("jax_cpu_collectives_implementation", "gloo"),
                          ("jax_cpu_enable_gloo_collectives", True)):
        try:
            jax.config.update(option, value)
            return option
        except (AttributeError, KeyError, ValueError):  # an option of another JAX version
            continue
    return None


def initialize(spec: ClusterSpec | None) -> bool:
    """Start ``jax.distributed`` for ``spec`` (nothing for ``None``); returns True if
    this process is now part of a multi-process run.

    Must run before anything starts a JAX backend. The CPU collectives are set to gloo,
    the heartbeat watchdog is started, and :mod:`deltasort_jax.files` is told that only
    process 0 writes. A coordinator that is not reachable (or processes that do not all
    join) within ``spec.init_timeout_s`` ends the process with a one-line error
    (:func:`abort`); JAX's own initialisation timeout is set a little later, so that
    this message comes first.

    Raises:
        ValueError: ``auto`` without a cluster environment JAX recognises, or JAX
            refuses the values.
    """
    if spec is None:
        return False
    if is_initialized():  # main() called again in this process: heartbeats again
        stop = _STATE.get("stop")
        if is_multiprocess() and (stop is None or stop.is_set()):
            _start_watchdog(spec.peer_timeout_s)
        return is_multiprocess()
    set_cpu_collectives()
    where = spec.coordinator or "the cluster's coordinator"
    timer = threading.Timer(spec.init_timeout_s, abort, args=(
        f"could not start the multi-process run within {spec.init_timeout_s} s: the coordinator at {where} "
        f"did not answer or not all {spec.num_processes or 'the'} processes joined (is process 0 running, "
        f"on the same port, and reachable from here? ${ENV_INIT_TIMEOUT} sets the wait)",))
    timer.daemon = True
    timer.start()
    try:
        jax.distributed.initialize(
            coordinator_address=spec.coordinator, num_processes=spec.num_processes,
            process_id=spec.process_id, initialization_timeout=spec.init_timeout_s + 30,
            heartbeat_timeout_seconds=3 * spec.peer_timeout_s, shutdown_timeout_seconds=SHUTDOWN_TIMEOUT_S,
            **({} if spec.auto else {"cluster_detection_method": "deactivate"}))
    except (ValueError, TypeError, RuntimeError) as exc:
        hint = " (--distributed auto found no cluster environment: give --coordinator, --num-processes " \
               "and --process-id)" if spec.auto else ""
        raise ValueError(f"jax.distributed could not start: {exc}{hint}") from exc
    finally:
        timer.cancel()
    files.set_writer(is_writer)
    _STATE["spec"] = spec
    if jax.process_count() > 1:
        _start_watchdog(spec.peer_timeout_s)
        _first_collective()
    return jax.process_count() > 1


def _first_collective() -> None:
    """A barrier right after start-up: every process can reach every other one before
    any work, and gloo's one-time "connected to N peer ranks" line (printed on stdout
    by its C++ code) goes to stderr, not into a command's ``--json`` output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        barrier("start")
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def is_initialized() -> bool:
    """Whether ``jax.distributed`` runs in this process (``jax.distributed.is_initialized``
    where JAX has it, its client otherwise); never starts a backend."""
    check = getattr(jax.distributed, "is_initialized", None)
    if check is not None:
        return bool(check())
    return _client() is not None


def is_multiprocess() -> bool:
    """True in a run of several processes (``jax.distributed`` with N > 1); does not
    start a JAX backend otherwise."""
    return is_initialized() and jax.process_count() > 1


def process_index() -> int:
    """This process's index (0 in a single-process run)."""
    return jax.process_index() if is_initialized() else 0


def process_count() -> int:
    """The number of processes of the run (1 in a single-process run)."""
    return jax.process_count() if is_initialized() else 1


def is_writer() -> bool:
    """True on the one process that writes files (process 0; always True alone)."""
    return process_index() == 0


# ---------------------------------------------------------------------------------
# collectives
# ---------------------------------------------------------------------------------
def allgather(tree: Any, what: str) -> Any:
    """Every process's ``tree`` (same structure and shapes everywhere), concatenated
    along axis 0 in process order, on every process.

    One collective (``multihost_utils.process_allgather``) per call whatever the
    number of leaves: each process's leaves are packed row by row into one ``uint8``
    array, so no dtype is ever converted (float64 and int64 survive without x64).

    Args:
        tree: pytree of arrays with a common leading axis (the process's slice).
        what: what is being gathered, for the error message.
    Returns:
        The tree of NumPy arrays, leading axis ``process_count()`` times longer.
    Raises:
        PeerLostError: the collective failed (a process died or is unreachable).
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    leaves = [np.ascontiguousarray(x) for x in leaves]
    if not is_multiprocess() or not leaves:
        return jax.tree_util.tree_unflatten(treedef, leaves)
    rows = leaves[0].shape[0]
    packed = np.concatenate([x.reshape(rows, math.prod(x.shape[1:])).view(np.uint8) for x in leaves], axis=1)
    try:
        gathered = np.asarray(multihost_utils.process_allgather(packed, tiled=True))
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PeerLostError(f"process {process_index()} of {process_count()} lost contact with the other "
                            f"processes during {what} ({first}): a process died or was killed; finished "
                            "sweep chunks are kept, rerun the same command (any number of processes) to "
                            "resume") from exc
    out, col = [], 0
    for x in leaves:
        size = x[:1].nbytes if rows else 0
        block = np.ascontiguousarray(gathered[:, col:col + size])
        out.append(block.view(x.dtype).reshape((gathered.shape[0],) + x.shape[1:]))
        col += size
    return jax.tree_util.tree_unflatten(treedef, out)


def all_true(flags, what: str):
    """Element-wise AND of a boolean vector over all processes (the vector itself alone)."""
    flags = np.asarray(flags, dtype=bool)
    if not is_multiprocess():
        return flags
    return allgather(flags[None], what).all(axis=0)


def barrier(name: str) -> None:
    """Wait until every process has reached ``barrier(name)`` (no-op alone)."""
    if is_multiprocess():
        allgather(np.zeros((1,), np.int8), f"the barrier {name!r}")


# ---------------------------------------------------------------------------------
# heartbeats
# ---------------------------------------------------------------------------------
def _client():
    # the coordination client jax.distributed made (orbax and others read the same attribute)
    return getattr(getattr(_jax_distributed, "global_state", None), "client", None)


def _start_watchdog(peer_timeout_s: float) -> None:
    client = _client()
    if client is None or not hasattr(client, "key_value_dir_get"):
        return  # another JAX: JAX's own heartbeat still ends the run
    stop = threading.Event()
    thread = threading.Thread(target=_watch, args=(client, jax.process_index(), jax.process_count(),
                                                   float(peer_timeout_s), stop),
                              name="deltasort-heartbeat", daemon=True)
    _STATE.update(stop=stop, thread=thread, client=client)
    thread.start()


def _watch(client, me: int, n: int, timeout: float, stop: threading.Event) -> None:
    """Post this process's heartbeat every :data:`HEARTBEAT_S` and check the others'."""
    last = {q: (None, time.monotonic()) for q in range(n) if q != me}
    beat = 0
    while not stop.is_set():
        beat += 1
        try:
            client.key_value_set(f"{_KEY}{me}", str(beat), allow_overwrite=True)
            entries = dict(client.key_value_dir_get(_KEY))
        except Exception as exc:  # the coordination service is gone: process 0 died
            if stop.is_set():
                return
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            abort(f"process {me} of {n} lost the coordinator (process 0) ({first}): it died or was "
                  "killed; finished sweep chunks are kept, rerun the same command to resume")
        now = time.monotonic()
        for q, (seen, since) in list(last.items()):
            value = entries.get(f"{_KEY}{q}", entries.get(f"{_KEY.rstrip('/')}/{q}"))
            if value == "done":  # finished its command (it may start another one): not silent
                last[q] = (value, now)
            elif value == "failed":
                abort(f"process {q} of {n} stopped with an error (see its output); process {me} stops too")
            elif value != seen:
                last[q] = (value, now)
            elif now - since > timeout:
                abort(f"process {q} of {n} stopped responding (no heartbeat for {timeout:.0f} s): it died, "
                      f"was killed or hangs; process {me} stops. Finished sweep chunks are kept, rerun the "
                      "same command (any number of processes) to resume")
        stop.wait(HEARTBEAT_S)


def finish(ok: bool) -> None:
    """Tell the other processes that this one is done (``ok``) or failed, and stop the
    heartbeat. The CLI calls it at the end of every command of a multi-process run."""
    stop, client = _STATE.get("stop"), _STATE.get("client")
    if stop is None or stop.is_set():
        return
    stop.set()
    _STATE["thread"].join(timeout=5 * HEARTBEAT_S)
    try:
        client.key_value_set(f"{_KEY}{jax.process_index()}", "done" if ok else "failed", allow_overwrite=True)
    except Exception:  # the coordinator is gone already: nothing to tell
        pass
