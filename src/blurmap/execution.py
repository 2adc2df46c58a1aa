"""How a job runs: threads, BLAS threads, projection type and route, chunks, progress.

These settings change the speed, never the method: in float64, every choice gives the same
labels (and costs to rounding).
"""

import contextlib
import threading
from dataclasses import dataclass

from threadpoolctl import threadpool_info, threadpool_limits

from .checks import check_choice, check_count

DTYPES = ("float64", "float32")
PROJECTIONS = ("auto", "gemm", "fft")
# From this many pixels per patch, the projections (which release the GIL) outweigh the
# alpha search's small numpy operations (which mostly hold it): threads then keep every core
# busy during the search, where BLAS alone leaves all but one idle
THREADS_FROM_PIXELS = 256


def blas_threads():
    """Threads the BLAS library uses (1 when none is found).

    Examples
    --------
    >>> blas_threads() >= 1
    True
    """
    counts = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    return max(counts) if counts else 1


class _SharedBlasLimit:
    """One process-wide BLAS thread limit, shared by every job that runs at once.

    BLAS libraries have a single thread count for the whole process, so a limit set by one
    job is seen by all. The first job to enter sets it and the last to leave restores the
    original count: two jobs run from two of the caller's threads can neither leave the
    limit behind nor restore it under each other's feet.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._users = 0
        self._limiter = None

    @contextlib.contextmanager
    def __call__(self, limit):
        with self._lock:
            if self._users == 0:
                self._limiter = threadpool_limits(limits=limit, user_api="blas")
            self._users += 1
        try:
            yield
        finally:
            with self._lock:
                self._users -= 1
                if self._users == 0:
                    self._limiter.restore_original_limits()
                    self._limiter = None


blas_limit = _SharedBlasLimit()
blas_limit.__doc__ = """Context manager: BLAS limited to ``limit`` threads while any job needs it.

Entered by the thread that starts a job, around the part where the job's own threads call
BLAS; the first job sets the limit, the last one out restores the original count.
"""


@dataclass(frozen=True)
class Execution:
    """Execution settings of a scoring job, checked when made.

    Parameters
    ----------
    workers : int, optional
        Threads sharing the PSFs of each chunk, the BLAS threads shared among them (no
        oversubscription). Default: the BLAS thread count for patches of 256 pixels or more
        (the projections dominate, and threads keep every core busy during the alpha
        search), 1 for smaller patches.
    dtype : {"float64", "float32"}, optional
        Type of the projections ``z = U^T y`` (the cost of the method); the alpha search is
        always float64.
    projection : {"auto", "gemm", "fft"}, optional
        Matrix products on copied patches, or FFT correlation of the image with the basis
        (dense grids only). "auto" decides from the shapes (see
        :func:`blurmap.scoring.projection_costs`).
    chunk_size : int, optional
        Patches scored at once: memory stays flat in the image size.
    progress : bool, optional
        Show a progress bar.

    Examples
    --------
    >>> Execution(workers=1).workers_for((25, 25))
    1
    >>> Execution(dtype="float16")
    Traceback (most recent call last):
    ...
    ValueError: dtype must be one of ('float64', 'float32'), got 'float16'
    """

    workers: int | None = None
    dtype: str = "float64"
    projection: str = "auto"
    chunk_size: int = 4096
    progress: bool = False

    def __post_init__(self):
        if self.workers is not None:
            check_count(self.workers, "workers", minimum=1)
        check_choice(self.dtype, "dtype", DTYPES)
        check_choice(self.projection, "projection", PROJECTIONS)
        check_count(self.chunk_size, "chunk_size", minimum=1)
        if not isinstance(self.progress, bool):
            raise TypeError(f"progress must be a bool, got {self.progress!r}")

    def workers_for(self, patch):
        """The thread count for patches of shape ``patch``."""
        if self.workers is not None:
            return self.workers
        return blas_threads() if patch[0] * patch[1] >= THREADS_FROM_PIXELS else 1
