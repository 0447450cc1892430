"""Worker-process entry points (importable, so spawn/forkserver can pickle them)."""

from __future__ import annotations

import os
import signal
import threading
import time

from .writer import pid_alive

__all__ = ["die_with", "init_worker", "run_one", "set_job"]

_JOB = None


def set_job(job) -> None:
    """Make ``job`` the current job of this process."""
    global _JOB
    _JOB = job


def die_with(parent_pid: int, poll_s: float = 0.2) -> None:
    """End this process as soon as ``parent_pid`` is gone, even after a SIGKILL of it.

    Two mechanisms: Linux's ``PR_SET_PDEATHSIG`` (SIGKILL when the process that forked this one
    exits; with the forkserver start method that is the fork server, which exits when its
    parent does) and a daemon thread that polls ``parent_pid`` and the parent pid every
    ``poll_s`` seconds. A killed worker may leave a temp file, which the next run removes.
    """
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the thread alone
        pass
    ppid = os.getppid()

    def watch() -> None:
        while pid_alive(parent_pid) and os.getppid() == ppid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="datagen-parent-watch", daemon=True).start()


def init_worker(job, parent_pid: int | None = None) -> None:
    """Pool initializer: store the job; one torch and one open3d thread per worker process;
    exit with the main process ``parent_pid`` (:func:`die_with`)."""
    set_job(job)
    if parent_pid is not None:
        die_with(parent_pid)
    from .sensor import set_ray_threads

    set_ray_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except Exception:  # pragma: no cover
        pass


def run_one(index: int) -> dict:
    """Generate scene ``index`` of the current job."""
    from .pipeline import generate_scene

    return generate_scene(_JOB, index)
