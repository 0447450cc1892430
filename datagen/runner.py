"""Worker-process entry points (importable, so spawn/forkserver can pickle them)."""

from __future__ import annotations

__all__ = ["init_worker", "run_one", "set_job"]

_JOB = None


def set_job(job) -> None:
    """Make ``job`` the current job of this process."""
    global _JOB
    _JOB = job


def init_worker(job) -> None:
    """Pool initializer: store the job; one torch and one open3d thread per worker process."""
    set_job(job)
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
