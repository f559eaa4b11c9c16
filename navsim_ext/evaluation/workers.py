"""Run a picklable function over tasks: in this process, on a process pool (default) or on Ray.

The same contract as nuPlan's ``worker_map`` with NAVSIM's worker choices (``sequential``,
``single_machine_thread_pool`` with processes, ``ray_distributed``), except that each task's result is handed to
``on_result`` as soon as it exists (the scoring journal and the caching index are written incrementally).
"""
from __future__ import annotations

import logging
import os
import sys
from typing import Any, Callable, Dict, List, Optional

logger = logging.getLogger(__name__)
WORKERS = ("sequential", "process", "ray")


def run_tasks(fn: Callable[[Any], Any], tasks: List[Any], worker: str = "process", num_workers: Optional[int] = None,
              on_result: Callable[[Any], None] = lambda result: None, start_method: str = "spawn",
              ray_address: Optional[str] = None, ray_local_mode: bool = False) -> None:
    """``on_result(fn(task))`` for every task, in completion order (task order for ``sequential``)."""
    if worker not in WORKERS:
        raise ValueError(f"worker must be one of {WORKERS}, got {worker!r}")
    if worker == "sequential" or not tasks:
        for task in tasks:
            on_result(fn(task))
    elif worker == "process":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        workers = max(1, min(num_workers or os.cpu_count() or 1, len(tasks)))
        context = multiprocessing.get_context(start_method)
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = [pool.submit(fn, task) for task in tasks]
            for future in as_completed(futures):
                on_result(future.result())
    else:
        _run_ray(fn, tasks, num_workers, on_result, ray_address, ray_local_mode)


def _run_ray(fn, tasks, num_workers, on_result, address, local_mode) -> None:
    """NAVSIM's RayDistributed in spirit: one remote call per task; ``address`` joins an existing cluster."""
    try:
        import ray
    except ImportError as error:  # pragma: no cover - ray is an optional dependency
        raise ImportError("worker=ray needs ray: pip install 'pie-navsim[ray]'") from error
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: Dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "ignore_reinit_error": True}
        if address:
            kwargs["address"] = address
        else:
            kwargs["num_cpus"] = num_workers or os.cpu_count()
            # local instance: workers see the driver's import path (agents defined outside installed packages)
            paths = [p for p in sys.path if p and os.path.isdir(p)]
            kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(paths)}}
        if local_mode:
            kwargs["local_mode"] = True  # tasks run serially in the driver (Ray < 2.10 only)
        try:
            ray.init(**kwargs)
        except RuntimeError as error:
            if not local_mode or "local_mode" not in str(error):
                raise
            kwargs.pop("local_mode")
            logger.warning("this Ray has no local_mode; starting a local single-node Ray instance instead")
            ray.init(**kwargs)
    try:
        remote_fn = ray.remote(fn)
        pending = [remote_fn.remote(task) for task in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                on_result(ray.get(ref))
    finally:
        if started_here:
            ray.shutdown()
