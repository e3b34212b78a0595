"""Ray's task API for the commands that shard episodes by seed: `generate`, `eval`, `dagger-collect`.

One way to start or join a cluster and one way to run a list of shard jobs on it, so every command with
`--ray` fails alike: Ray not installed, or an address where no cluster answers, is one line and exit 2
(an `InputError`), not a traceback or Ray's own minutes of retries. Each job's result comes back to the
driver as a value (no shared filesystem needed), tagged with the job's index, in completion order: the
caller puts the results back in seed order, so the files it writes do not depend on Ray.
"""

from __future__ import annotations

import os
import socket
from typing import Callable, Iterator, Sequence

from ..core.errors import InputError

CONNECT_TIMEOUT_S = 5.0


def _check_reachable(address: str) -> None:
    """Refuse a HOST:PORT (or ray://HOST:PORT) where nothing listens, in one short try: `ray.init`
    itself retries for minutes and then exits the process."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return  # "auto" and the like: Ray looks the cluster up itself and raises ConnectionError quickly
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise InputError(f"--ray {address}: no Ray cluster answers there ({e.strerror or e})") from None


def connect(address: str):
    """The `ray` module, initialised: `local` starts a Ray of its own on this machine (one worker per
    core), any other value joins the cluster at that address; a Ray this process started already (a
    test's, say) is used as it is."""
    try:
        import ray
    except ModuleNotFoundError:
        raise InputError(f"--ray {address}: needs the optional package 'ray' (pip install 'asciivla[ray]')") from None
    if ray.is_initialized():
        return ray
    if address == "local":  # a Ray of its own, even where `ray start` runs one on this machine
        ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
        return ray
    _check_reachable(address)
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    except ConnectionError as e:
        # Ray 2.60 (this venv): `ray start` turns token authentication on; a driver joins only with its token
        hint = "" if os.environ.get("RAY_AUTH_MODE") else \
            "; a cluster from `ray start` wants RAY_AUTH_MODE=token and its token (~/.ray/auth_token or RAY_AUTH_TOKEN)"
        raise InputError(f"--ray {address}: could not join a Ray cluster there ({e}){hint}") from None
    return ray


def run(fn: Callable, jobs: Sequence, address: str, *, num_gpus: float = 0.0) -> Iterator[tuple[int, object]]:
    """Submit `fn(job)` for every job as a Ray task (connecting first, so a cluster that is not there
    fails here, before the caller draws a progress bar); returns an iterator of (index, result) in the
    order the tasks finish.

    A task that raised an `InputError` (a model path the worker cannot read, say) re-raises it as
    itself, so the command still prints one line; any other failure propagates as Ray's error, with
    the worker's traceback. Tasks still pending when the caller stops (an error, Ctrl-C) are cancelled."""
    ray = connect(address)
    task = ray.remote(num_cpus=1, num_gpus=num_gpus)(fn)
    return _finished(ray, {task.remote(job): i for i, job in enumerate(jobs)})


def _finished(ray, index: dict) -> Iterator[tuple[int, object]]:
    pending = list(index)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                value = ray.get(done[0])
            except ray.exceptions.RayTaskError as e:
                if isinstance(e.cause, InputError):
                    raise e.cause from None
                raise
            yield index[done[0]], value
    finally:
        for ref in pending:
            ray.cancel(ref)
