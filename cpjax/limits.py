"""Sizes checked against what the machine can hold, before anything is allocated.

The floors that allocate (the action sets, the episode driver, the seed lists) estimate the bytes a
size asks for from the shapes and call :func:`check_memory`; integers that JAX stores as 32-bit
(steps, budgets, seeds) are checked by :func:`check_int32` and :func:`check_seed`.  Each refusal is a
``ValueError`` naming the value and the limit (one line at the command line).  Imports nothing of cpjax.
"""

from __future__ import annotations

import os

INT32_MAX = 2**31 - 1


def available_memory() -> int:
    """Bytes this process may still allocate: the smallest of the memory available now
    (``/proc/meminfo``'s ``MemAvailable``, else ``os.sysconf``) and the address-space limit."""
    limits = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    limits.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    if not limits:
        try:
            limits.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            pass
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
        if soft != resource.RLIM_INFINITY:
            limits.append(soft)
    except (ImportError, OSError, ValueError):
        pass
    return min(limits) if limits else 2**63


def _bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError


def check_memory(what: str, nbytes: float, hint: str = "") -> None:
    """Refuse ``what`` when its estimated ``nbytes`` exceed the memory available (:func:`available_memory`).

    Raises:
      ValueError: naming ``what``, the estimate and the limit, then ``hint`` (how to lower it).
    """
    avail = available_memory()
    if nbytes > avail:
        raise ValueError(f"{what} needs ~{_bytes(nbytes)}, more than the {_bytes(avail)} of memory available"
                         + (f": {hint}" if hint else ""))


def check_int32(name: str, value: int, low: int = -INT32_MAX - 1) -> None:
    """Refuse an integer outside ``[low, 2**31 - 1]`` (what a 32-bit JAX integer holds), naming it."""
    if not low <= value <= INT32_MAX:
        raise ValueError(f"{name}={value} is out of range; allowed: {low}..{INT32_MAX}")


def check_seed(name: str, value: int) -> None:
    """Refuse a seed outside ``[0, 2**31 - 1]``: a PRNG key holds 32 bits (``2**32`` aliases ``0``,
    ``-1`` aliases ``2**32 - 1``) and seed arrays are int32, naming it."""
    check_int32(name, value, 0)


def check_ranges(cfg, positive: tuple[str, ...] = (), nonnegative: tuple[str, ...] = (),
                 unit: tuple[str, ...] = (), sizes: tuple[str, ...] = ()) -> None:
    """A config dataclass's numbers in range: every float field finite; ``positive`` ones > 0,
    ``nonnegative`` ones >= 0, ``unit`` ones in [0, 1]; ``sizes`` tuples of ints >= 1 (layer widths).

    Raises:
      ValueError: naming the class, the field, what is allowed and the value.
    """
    import dataclasses
    import math

    name = type(cfg).__name__
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{name}.{f.name} must be a finite number, got {v}")
    for rule, fields, ok in (("> 0", positive, lambda v: v > 0), (">= 0", nonnegative, lambda v: v >= 0),
                             ("in [0, 1]", unit, lambda v: 0 <= v <= 1)):
        for k in fields:
            if not ok(getattr(cfg, k)):
                raise ValueError(f"{name}.{k} must be {rule}, got {getattr(cfg, k)}")
    for k in sizes:
        v = tuple(getattr(cfg, k))
        if not v or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in v):
            raise ValueError(f"{name}.{k} must be layer widths >= 1, got {v}")
