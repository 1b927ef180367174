"""Creating thousands of objects or meshes in an order that Blender inserts cheaply.

Blender keeps each ID type's list sorted by name (``id_sort_by_name``). A new ID is compared with the
IDs of the 512-ID block, counted from the end of the list, that holds its place: in bpy 5.0-5.3 one
case-insensitive comparison for every ID from the block's start up to that place, each as long as the
two names' common prefix. Created in plain name order, every new ID lands at the block's end: 511
comparisons of names that share most of their length (IFC names do: ``IfcWall/Basic Wall:Generic -
200mm:…``), 75-170 us an object against ~11 us. ``creation_order`` keeps the number of IDs after each
insertion at 511 modulo 512, so the place is the block's second ID: it creates the largest names first,
in descending order, as many as that takes, then the others in ascending order, and creates one more
large name whenever the ascending names pass an existing one. Correctness does not depend on any of
this: only the time does.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right

import bpy

BLOCK = 512  # id_sort_by_name's step (ID_SORT_STEP_SIZE)
NAME_BYTES = bpy.types.ID.bl_rna.properties["name"].length_max - 1  # 63 in 4.2, 255 from 4.5


def order_key(name: str) -> bytes:
    """A key that sorts names as Blender sorts IDs: bytes, ASCII letters case-insensitively."""
    return name.encode().lower()


def order_keys(names) -> list[bytes]:
    """``order_key`` of each name (one comprehension: 21 k names in ~4 ms)."""
    return [n.encode().lower() for n in names]


def _fit(name: str, n_bytes: int) -> str:
    """``name`` cut to at most ``n_bytes`` UTF-8 bytes, on a character boundary (as Blender cuts)."""
    raw = name.encode()
    return name if len(raw) <= n_bytes else raw[:n_bytes].decode(errors="ignore")


def unique_names(wanted: list[str], taken) -> list[str]:
    """Names Blender keeps as given: cut to its length limit, and ``.001``, ``.002``… added to repeats
    and to names in ``taken`` (the local names of that ID type), as Blender would add them."""
    used = set(taken)
    out = []
    for name in wanted:
        name = _fit(name, NAME_BYTES)
        k = 0
        candidate = name
        while candidate in used:
            k += 1
            suffix = f".{k:03d}"
            candidate = _fit(name, NAME_BYTES - len(suffix)) + suffix
        used.add(candidate)
        out.append(candidate)
    return out


def creation_order(names: list[str], existing) -> list[int]:
    """Indices of ``names`` (unique, none of them in ``existing``) in the order to create them, given the
    local names already in that ID type's list (``existing``)."""
    keys = order_keys(names)
    idx = sorted(range(len(names)), key=keys.__getitem__)
    n = len(idx)
    if n < 2 * BLOCK:  # too few to pay for the descending start
        return idx
    ascending = [keys[i] for i in idx]
    # For each existing name, the first ascending name not before it: from there on it is no longer after.
    passed_at = sorted(bisect_left(ascending, order_key(e)) for e in existing)
    order: list[int] = []
    lo, hi = 0, n
    while lo < hi:
        after = len(passed_at) - bisect_right(passed_at, lo) + n - hi
        top_up = min((BLOCK - 1 - after) % BLOCK, hi - lo - 1)  # large names, descending
        order.extend(reversed(idx[hi - top_up:hi]))
        hi -= top_up
        k = bisect_right(passed_at, lo)  # the next ascending name that passes an existing one
        end = min(passed_at[k] if k < len(passed_at) else n, hi)
        end = max(end, lo + 1)
        order.extend(idx[lo:end])
        lo = end
    return order


def local_names(ids) -> list[str]:
    """The names of the local IDs of a ``bpy.data`` collection (linked IDs sort apart)."""
    return [i.name for i in ids if i.library is None]
