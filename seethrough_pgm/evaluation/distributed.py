"""Running images on a Dask distributed cluster (``--scheduler ADDRESS`` of ``run`` and ``evaluate``).

One task per image. A task writes its results itself, atomically, into the same cache or output
folder a local run uses, so the folder must be one the workers share (a loopback cluster, NFS).
Where a worker dies, the scheduler gives its tasks to another worker (``allowed_failures``);
a task that keeps killing workers ends as a lost image, which the caller reports and a rerun
picks up. Nothing a dead worker half-wrote is ever read: every file is renamed into place whole.

Workers rebuild the method objects from a small picklable spec (once per worker process), so
no torch model travels over the network.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence
from typing import Any

from tqdm import tqdm

__all__ = ["check_scheduler", "client_for", "map_tasks", "run_study"]

_MISSING = ("Dask distributed is not installed; install the extra: "
            "python3 -m pip install 'seethrough-pgm[distributed]'")


def check_scheduler(address: str) -> None:
    """Raise ImportError (distributed missing) or ValueError (not an address) with one line."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ImportError(_MISSING) from None
    if not isinstance(address, str) or not address.strip() or any(c.isspace() for c in address):
        raise ValueError(f"expected a scheduler address such as tcp://host:8786, got {address!r}")
    if "://" not in address and ":" not in address:
        raise ValueError(f"expected a scheduler address such as tcp://host:8786, got {address!r}")


def client_for(address: str, timeout: float = 30.0):
    """A ``distributed.Client`` of ``address``; ValueError naming it where none answers."""
    check_scheduler(address)
    from distributed import Client

    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"no Dask scheduler answers at {address!r} ({type(exc).__name__}: {exc})") from None


def map_tasks(address: str, fn: Callable, args: Sequence[Any], *, progress: bool = False,
              desc: str = "tasks", deadline: float | None = None,
              on_done: Callable[[Any, Any], None] | None = None) -> dict:
    """Run ``fn(a)`` for every ``a`` on the cluster; returns ``{"done": n, "lost": [(a, error)]}``.

    Tasks are submitted with ``pure=False`` (each runs once per call) and ``retries=1``; a task
    lost with its worker is resubmitted by the scheduler. ``deadline`` (``time.time()``): tasks
    not started by then are cancelled.
    """
    from distributed import as_completed

    client = client_for(address)
    try:
        futs = {client.submit(fn, a, pure=False, retries=1): a for a in args}
        lost = []
        done = 0
        bar = tqdm(total=len(futs), desc=desc, unit="img", disable=not progress)
        for fut in as_completed(list(futs)):
            a = futs[fut]
            try:
                res = fut.result()
                done += 1
                if on_done is not None:
                    on_done(a, res)
            except Exception as exc:  # noqa: BLE001 - a lost task: reported, rerun picks it up
                lost.append((a, f"{type(exc).__name__}: {exc}".splitlines()[0]))
            bar.update(1)
            if deadline is not None and time.time() > deadline:
                pending = [f for f in futs if not f.done()]
                client.cancel(pending)
                break
        bar.close()
        return {"done": done, "lost": lost}
    finally:
        client.close()


# ------------------------------------------------------------------ evaluate
_STUDIES: dict[str, Any] = {}


def _study_task(task):
    """Worker side: run one image of a study (the study is rebuilt once per worker from its
    class, pickled by reference, and its spec)."""
    import cloudpickle
    import torch

    study_cls, spec, item = task
    key = hashlib.sha256(cloudpickle.dumps(spec)).hexdigest()
    st = _STUDIES.get(key)
    if st is None:
        torch.set_num_threads(1)
        st = study_cls(**spec)
        st.prepare()
        _STUDIES.clear()
        _STUDIES[key] = st
    return st.run_item(item)


def run_study(study, items: Sequence, address: str, progress: bool = False,
              deadline: float | None = None) -> dict:
    """Run a :class:`~seethrough_pgm.evaluation.study.Study`'s images on the cluster."""
    spec = study.spec()
    todo = [it for it in items if not all(study.done(m, it.stem) for m in study.methods)]
    return map_tasks(address, _study_task, [(type(study), spec, it) for it in todo], progress=progress,
                     desc="evaluate", deadline=deadline)
