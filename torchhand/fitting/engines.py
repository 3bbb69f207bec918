"""Where the chunks of a data-set fit run: this process, or a Ray cluster.

Both run the same :func:`~torchhand.fitting.dataset.fit_chunk` on the same chunks, so they write
the same files — bit for bit when both run torch with the same number of threads (``threads``;
a Ray task uses one unless the config says otherwise): BLAS splits batched triangular solves by
thread, which moves the last bits (about 1e-11 px). Ray is optional (``pip install "torchhand[ray]"``); its tasks each take one CPU
and return their results to the driver, which alone writes files — a worker needs no shared
file system for the output, only read access to the inputs.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Iterator

from ..io.config import FitConfig

__all__ = ["run_chunks"]


def run_chunks(chunks: list, config: FitConfig, *, engine: str = "local",
               address: str | None = None, workers: int | None = None,
               progress=None) -> Iterator[list]:
    """Yield each chunk's results (in completion order for Ray). ``progress(t, T)``: frames
    within a local chunk (Ray tasks report per chunk)."""
    from .dataset import fit_chunk

    if engine == "local":
        for c in chunks:
            yield fit_chunk(c, config, progress)
    elif engine == "ray":
        yield from _run_ray(chunks, config, address, workers)
    else:
        raise ValueError(f"engine: expected 'local' or 'ray', got {engine!r}")


def _run_ray(chunks: list, config: FitConfig, address: str | None, workers: int | None):
    try:
        import ray
    except ImportError:
        raise ImportError("engine 'ray' needs Ray: pip install \"torchhand[ray]\"") from None
    from .dataset import fit_chunk

    if not chunks:
        return
    started = False
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address is None:
            ray.init(num_cpus=workers, **kw)
        else:
            ray.init(address=address, **kw)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(fit_chunk)
        # each task's torch uses its own CPU: threads = 1 unless the config says otherwise
        cfg = config if config.threads else replace(config, threads=1)
        pending = [task.remote(c, cfg) for c in chunks]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:  # a cluster joined by address keeps running; a local one stops
            ray.shutdown()
