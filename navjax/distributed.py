"""Several processes, one study: ``jax.distributed`` for the Monte Carlo and the fit (issue 18).

A fleet's Monte Carlo or a fit over many drives outgrows one host.  Both run across processes:

- **Monte Carlo** (navjax.mc.run_study): the runs of each chunk are sharded over every device of
  every process (a global mesh along the run axis, one SPMD program); each process gets the whole
  chunk's metrics back (:func:`navjax.mc._host`), so every process holds the same study.
- **Fit** (tuning.loss.make_loss): drive ``i`` belongs to process ``i mod P`` (:func:`mine`); each
  process prepares and filters its own drives only, and the per-drive terms (log-likelihood,
  gradient, score, Fisher information) are gathered in the drives' order (:func:`gather`) and
  summed in that order, the same additions as in one process: the fit takes the same steps.

Only process 0 writes outputs (:func:`is_main`).

Starting the processes:

- one host: ``navjax montecarlo ... --processes N`` (and ``navjax fit ... --processes N``) starts
  N worker processes of the same command (:func:`launch`): the worker of rank 0 prints and writes,
  the others are silent unless one fails;
- a cluster: set ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0), ``JAX_NUM_PROCESSES`` and
  ``JAX_PROCESS_ID`` in each process's environment (or only the address, under a scheduler that
  ``jax.distributed.initialize`` detects: SLURM, Open MPI, Kubernetes) and start the same command in
  each; :func:`initialize` (called by the command line before any JAX work) joins them.

On the CPU the processes talk through gloo (JAX's default CPU collectives).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import threading
import time

ADDRESS = "JAX_COORDINATOR_ADDRESS"  # read by jax.distributed.initialize itself
PROCESSES = "JAX_NUM_PROCESSES"
PROCESS_ID = "JAX_PROCESS_ID"
LAUNCHER = "NAVJAX_LAUNCHER_PID"  # set by launch(): the worker exits when that process is gone


def requested() -> bool:
    """Whether this process's environment asks it to join a distributed run."""
    return bool(os.environ.get(ADDRESS, "").strip())


def initialize() -> int:
    """Join the distributed run the environment describes (:data:`ADDRESS`, :data:`PROCESSES`,
    :data:`PROCESS_ID`; without the last two, JAX's cluster detection); returns the process
    count (1: nothing to join).  Call before any JAX computation."""
    if not requested():
        return 1
    import jax

    from navjax.errors import NavjaxError

    def env_int(name):
        v = os.environ.get(name, "").strip()
        if not v:
            return None
        try:
            return int(v)
        except ValueError:
            raise NavjaxError(f"must be a whole number, got {v!r}", field=name) from None

    n, i = env_int(PROCESSES), env_int(PROCESS_ID)
    try:
        jax.distributed.initialize(os.environ[ADDRESS].strip(), num_processes=n, process_id=i,
                                   initialization_timeout=120)
    except (RuntimeError, ValueError) as e:
        raise NavjaxError(f"cannot join the distributed run at {os.environ[ADDRESS]!r}: "
                          f"{str(e).splitlines()[0]}", field=ADDRESS) from None
    return jax.process_count()


def count() -> int:
    """The number of processes of the run (1 when not distributed)."""
    import jax

    return jax.process_count()


def rank() -> int:
    import jax

    return jax.process_index()


def is_main() -> bool:
    """Process 0: the one that prints and writes."""
    return rank() == 0


def mine(n: int) -> list:
    """The indices of the items (drives) of ``n`` that belong to this process: ``i mod P == rank``."""
    return list(range(rank(), n, count()))


def gather(local: list, n: int) -> list:
    """Every process's items, in the global order: ``local`` holds this process's items
    (:func:`mine` of ``n``), each a PyTree of arrays of one structure and shape; returns the
    ``n`` items as NumPy PyTrees, the same on every process.  Every process must call it, with
    the same ``n`` (a collective)."""
    import jax
    import numpy as np

    P = count()
    if P == 1:
        return [jax.tree_util.tree_map(np.asarray, x) for x in local]
    from jax.experimental import multihost_utils

    per = -(-n // P)  # items per process, the last ones padded
    if not local:
        raise ValueError("gather needs one item on each process for its shapes (more processes than items?)")
    pad = [local[0]] * (per - len(local))
    stacked = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *(list(local) + pad))
    every = multihost_utils.process_allgather(stacked)  # (P, per, ...)
    return [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a[i % P, i // P]), every) for i in range(n)]


# ------------------------------------------------------------------------------ local launcher


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _last_line(path) -> str:
    try:
        with open(path, errors="replace") as f:
            lines = [ln.strip() for ln in f if ln.strip()]
    except OSError:
        return ""
    errors = [ln for ln in lines if ln.startswith("navjax: error")]
    return (errors or lines or [""])[-1]


def launch(argv: list, n: int, *, poll_s: float = 0.2, grace_s: float = 5.0, linger_s: float = 60.0) -> int:
    """Run ``navjax ARGV`` as ``n`` processes of one distributed run on this host and wait for
    them: rank 0 keeps this terminal; the others print nothing unless they fail.  Returns rank
    0's exit code.  When another rank fails, rank 0 has ``grace_s`` to fail too (bad input fails
    every rank: rank 0 has printed the one line); otherwise the launcher prints one line naming the
    failed rank and returns 2.  Whatever is still running then is stopped (a collective would wait
    for the dead one), and so are ranks still running ``linger_s`` after rank 0 succeeded."""
    port = _free_port()
    logs, procs = [], []
    base = {**os.environ, ADDRESS: f"127.0.0.1:{port}", PROCESSES: str(n), LAUNCHER: str(os.getpid())}
    cmd = [sys.executable, "-m", "navjax.cli", *argv]
    try:
        for i in range(n):
            env = {**base, PROCESS_ID: str(i)}
            if i == 0:
                procs.append(subprocess.Popen(cmd, env=env))
                logs.append(None)
            else:
                log = tempfile.NamedTemporaryFile(prefix=f"navjax-rank{i}-", suffix=".log", delete=False)
                logs.append(log.name)
                procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=log))
                log.close()
        t_fail = t_done = None
        while True:
            codes = [p.poll() for p in procs]
            failed = [i for i, c in enumerate(codes) if i > 0 and c not in (None, 0)]
            now = time.monotonic()
            if codes[0] not in (None, 0):
                return codes[0]  # rank 0 printed why
            if failed:
                t_fail = t_fail or now
                if codes[0] == 0 or now - t_fail > grace_s:
                    break
            elif codes[0] == 0:
                t_done = t_done or now
                if all(c is not None for c in codes) or now - t_done > linger_s:
                    return 0
            time.sleep(poll_s)
        i = failed[0]
        print(f"navjax: error: process {i} of {n} failed (exit {codes[i]}): {_last_line(logs[i]) or 'no output'}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("navjax: interrupted", file=sys.stderr)
        return 130
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        for log in logs:
            if log:
                try:
                    os.unlink(log)
                except OSError:
                    pass


def watch_parent() -> None:
    """In a worker started by :func:`launch` (:data:`LAUNCHER` set): exit when the launcher is gone
    (a killed launcher must not leave workers waiting in a collective).  Elsewhere nothing."""
    try:
        parent = int(os.environ.get(LAUNCHER, ""))
    except ValueError:
        return

    def loop():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=loop, daemon=True).start()
