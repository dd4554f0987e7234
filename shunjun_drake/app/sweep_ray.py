"""The sweep's bouts as Ray tasks, for teams that tune on more than one machine.

Ray is an optional extra (``pip install 'shunjun_drake[ray]'``); only this module
imports it, and only `shunjun sweep --ray` imports this module.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import ray

from shunjun_drake.app.sweep import BoutJob, run_bout


def ray_runner(address: str) -> Callable[[list[BoutJob], int], Iterator[dict]]:
    """A runner for run_sweep: each bout a Ray task on the cluster at `address`, or, for
    "local", on a Ray started here with `workers` CPUs (shut down after)."""
    def run(jobs: list[BoutJob], workers: int) -> Iterator[dict]:
        started = not ray.is_initialized()
        if started:
            if address == "local":
                ray.init(num_cpus=max(workers, 1), include_dashboard=False,
                         log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        try:
            task = ray.remote(num_cpus=1)(run_bout)
            pending = [task.remote(job) for job in jobs]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            if started:
                ray.shutdown()
    return run
