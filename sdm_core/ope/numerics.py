"""Matrix products that stay on one thread, for the thin, memory-bound products of the passes.

OpenBLAS runs a product on several threads once ``m n k`` exceeds 2^18 (65536 times its
GEMM_MULTITHREAD_THRESHOLD). The products of offline evaluation are thin (a few dozen columns)
and memory-bound, so threads gain little, and on a busy machine a thread waiting for a core
stalls the product several times over: :func:`thin_matmul` computes them in pieces below that
size.
"""

from __future__ import annotations

import numpy as np

from sdm_core.learner import FloatArray, IntArray

SINGLE_THREAD_PRODUCT = 2**18


def thin_matmul(A: FloatArray, B: FloatArray) -> FloatArray:
    """``A @ B`` in pieces of at most :data:`SINGLE_THREAD_PRODUCT` multiply-adds: blocks of the
    rows of ``A`` if it is tall, else blocks of the shared dimension (whose products add up)."""
    (m, k), n = A.shape, B.shape[1]
    if m * n * k <= SINGLE_THREAD_PRODUCT:
        product: FloatArray = A @ B
        return product
    if m >= k:  # tall A: blocks of rows
        step = max(1, SINGLE_THREAD_PRODUCT // (n * k))
        out = np.empty((m, n))
        for start in range(0, m, step):
            np.matmul(A[start : start + step], B, out=out[start : start + step])
        return out
    step = max(1, SINGLE_THREAD_PRODUCT // (m * n))
    total = np.zeros((m, n))
    for start in range(0, k, step):
        total += A[:, start : start + step] @ B[start : start + step]
    return total


def matvec(A: FloatArray, v: FloatArray) -> FloatArray:
    """``A @ v`` without BLAS, whose matrix-vector product also starts threads early."""
    product: FloatArray = np.einsum("ij,j->i", A, v)
    return product


def chosen(values: FloatArray, arms: IntArray) -> FloatArray:
    """``values[i, arms[i]]`` of every row: one flat ``take`` when ``values`` is contiguous."""
    n, K = values.shape
    if values.flags.c_contiguous:
        picked: FloatArray = np.take(values.reshape(-1), np.arange(0, n * K, K) + arms)
        return picked
    fancy: FloatArray = values[np.arange(n), arms]
    return fancy


def squares(x: FloatArray) -> float:
    """``sum x_i^2``, without BLAS (its dot product too starts threads early)."""
    return float(np.einsum("i,i->", x, x))
