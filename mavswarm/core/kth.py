"""Order statistics for the compiled kernels (numba's own sort is slow on short rows)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def kth_smallest(a: np.ndarray, k: int) -> float:
    """The k-th smallest of a (0-based), in place: afterwards a[:k] <= a[k] <= a[k+1:]."""
    left, right = 0, a.size - 1
    while right > left:
        mid = (left + right) // 2  # median of three as the pivot
        if a[mid] < a[left]:
            a[mid], a[left] = a[left], a[mid]
        if a[right] < a[left]:
            a[right], a[left] = a[left], a[right]
        if a[right] < a[mid]:
            a[right], a[mid] = a[mid], a[right]
        pivot = a[mid]
        i, j = left, right
        while i <= j:
            while a[i] < pivot:
                i += 1
            while pivot < a[j]:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            right = j
        elif k >= i:
            left = i
        else:
            break
    return a[k]
