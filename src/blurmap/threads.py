"""The BLAS thread count, shared by the parts that split work across threads."""

from threadpoolctl import threadpool_info


def blas_threads():
    """Threads the BLAS library uses (1 when none is found).

    Examples
    --------
    >>> blas_threads() >= 1
    True
    """
    counts = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    return max(counts) if counts else 1
