"""A max-heap held in preallocated arrays (keys, items): the collapse's widest-path search."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def heap_push(keys, items, size, key, item):
    """Push onto a max-heap held in keys/items[:size]; return the new size (the heap is
    left as it is when full: the search then misses an improvement, never an array end)."""
    if size >= keys.shape[0]:
        return size
    i = size
    keys[i] = key
    items[i] = item
    while i > 0:
        parent = (i - 1) // 2
        if keys[parent] >= keys[i]:
            break
        keys[parent], keys[i] = keys[i], keys[parent]
        items[parent], items[i] = items[i], items[parent]
        i = parent
    return size + 1


@njit(cache=True)
def heap_pop(keys, items, size):
    """Pop the max of keys/items[:size]; return (key, item, new size)."""
    key, item = keys[0], items[0]
    size -= 1
    keys[0], items[0] = keys[size], items[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and keys[left + 1] > keys[left]:
            child = left + 1
        if keys[i] >= keys[child]:
            break
        keys[child], keys[i] = keys[i], keys[child]
        items[child], items[i] = items[i], items[child]
        i = child
    return key, item, size
