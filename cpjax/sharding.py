"""Devices for data parallelism: one mesh axis over the first n devices, and a batch placed on it.

Everything sharded in cpjax uses one 1-D ``Mesh`` whose axis is named ``AXIS``: the K candidates of
a CP decision (``CPConfig.devices``), the seeds of a study (``Study(devices=...)``) and PPO's
environments (``make_train(..., devices=...)``).  A batch whose size is not a multiple of the device
count is padded with copies of its last entry and the padding is dropped after (``pad_batch`` /
``unpad``); the padded entries are ordinary, valid work whose results nobody reads.

A study can split both at once on a 2-D mesh (:func:`make_mesh_2d`, axes ``(PROC, DEV)``, one row
per process): its seeds over ``PROC``, each CP decision's candidates over ``DEV``, the devices of
one process (``Study(mesh=...)`` with ``CPConfig(devices=D, axis=DEV)``).

    mesh = make_mesh("all")                      # or make_mesh(2)
    run = jax.jit(shard_batched(make_episode_fn(...), mesh, (0, None, None, 0), out_axis=(0, 1)))
    metrics, trace = call_padded(run, mesh, (keys, env_params, victim_params, params), (0, None, None, 0), (0, 1))
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from cpjax.types import PyTree

AXIS = "d"  # the one mesh axis: data / candidates
PROC, DEV = "proc", "dev"  # the 2-D mesh's axes: seeds over the processes, candidates over each one's devices

__all__ = ["AXIS", "PROC", "DEV", "resolve_devices", "make_mesh", "make_mesh_2d", "batch_sharding", "replicated",
           "pad_batch", "unpad", "shard_batch", "shard_batched", "call_padded", "uncommitted"]


def resolve_devices(devices: int | str | None) -> int:
    """The device count an option names: ``"all"`` / ``0`` / ``None`` -> every device, an int (or its
    string) -> that many.

    Raises:
      ValueError: not ``"all"`` or an int in ``1..jax.device_count()``.
    """
    n_avail = jax.device_count()
    if devices is None or devices == "all" or devices == 0 or devices == "0":
        return n_avail
    try:
        n = int(devices)
    except (TypeError, ValueError):
        raise ValueError(f"devices must be 'all' or an int >= 1, got {devices!r}") from None
    if jax.process_count() > 1 and n not in (1, n_avail):
        raise ValueError(f"devices={devices!r}: over {jax.process_count()} processes a batch is split over every "
                         f"device of the global mesh; allowed: 'all' ({n_avail}), or 1 (every process runs the "
                         "whole batch)")
    if not 1 <= n <= n_avail:
        raise ValueError(
            f"devices={devices!r}: need 1 <= devices <= {n_avail} (jax.device_count() on "
            f"{jax.default_backend()}; on the CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N)"
        )
    return n


def make_mesh(devices: int | str | Sequence[jax.Device] | None = "all") -> Mesh:
    """A 1-D mesh with axis ``AXIS`` over the first ``devices`` of ``jax.devices()`` (or those given)."""
    if isinstance(devices, (list, tuple)):
        devs = list(devices)
    else:
        devs = jax.devices()[: resolve_devices(devices)]
    return Mesh(devs, (AXIS,))


def make_mesh_2d(rows: int | None = None) -> Mesh:
    """A 2-D mesh ``(PROC, DEV)`` over every device: ``rows`` rows (default: one per process), each
    row the devices of one process, in process order.

    Args:
      rows: a multiple of ``jax.process_count()`` that divides every process's device count; more rows
        than processes split each process's devices into several rows (one process of forced host
        devices then lays out what several processes would).
    Raises:
      ValueError: ``rows`` that does not split the devices so.
    """
    procs, local = jax.process_count(), jax.local_device_count()
    rows = procs if rows is None else int(rows)
    if rows < 1 or rows % procs or local % (rows // procs):
        raise ValueError(f"a 2-D mesh of {rows} rows over {procs} process(es) of {local} device(s) each: rows must "
                         f"be a multiple of {procs} that splits each process's devices evenly")
    devs = sorted(jax.devices(), key=lambda d: (d.process_index, d.id))
    return Mesh(np.array(devs, dtype=object).reshape(rows, -1), (PROC, DEV))


def batch_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Arrays split over the mesh along dimension ``axis`` (the batch), replicated otherwise."""
    return NamedSharding(mesh, P(*([None] * axis), AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh, P())


def _size(tree: PyTree, axis: int = 0) -> int:
    sizes = {x.shape[axis] for x in jax.tree.leaves(tree)}
    if len(sizes) != 1:
        raise ValueError(f"every leaf of a batch needs the same size on axis {axis}, got sizes {sorted(sizes)}")
    return sizes.pop()


def pad_batch(tree: PyTree, multiple: int, axis: int = 0) -> tuple[PyTree, int]:
    """Pad every leaf along ``axis`` to a multiple of ``multiple`` with copies of its last entry.

    Returns:
      ``(padded, b)``: ``b`` the original size, for :func:`unpad`.
    """
    b = _size(tree, axis)
    pad = -b % multiple
    if not pad:
        return tree, b

    def one(x):
        last = jax.lax.slice_in_dim(x, b - 1, b, axis=axis)
        reps = [1] * x.ndim
        reps[axis] = pad
        return jnp.concatenate([x, jnp.tile(last, reps)], axis=axis)

    return jax.tree.map(one, tree), b


def unpad(tree: PyTree, b: int, axis: int = 0) -> PyTree:
    """The first ``b`` entries along ``axis`` of every leaf (drops :func:`pad_batch`'s padding)."""
    return jax.tree.map(lambda x: jax.lax.slice_in_dim(x, 0, b, axis=axis), tree)


def _pad_args(args: tuple, in_axes: Sequence[int | None], multiple: int) -> tuple[list, int | None]:
    """Every batched argument (``in_axes`` not None) padded to a multiple of ``multiple``; the batch's
    original size (None when no argument is batched)."""
    b = None
    padded = []
    for x, a in zip(args, in_axes):
        if a is not None:
            x, b = pad_batch(x, multiple, a)
        padded.append(x)
    return padded, b


def call_chunked(fn: Callable, args: tuple, in_axes: Sequence[int | None], chunk: int, out_axis: Any = 0) -> Any:
    """Calls a batched ``fn`` on fixed-size chunks of ``chunk`` entries (the last one padded with
    copies of the last entry), one compiled shape for any batch, and joins the outputs along
    ``out_axis`` (a tuple for a tuple output; ``None`` entries, and ``None`` outputs, pass through).

    Why: XLA picks its kernels (GEMM blocking, vector widths) per batch size, so one entry's float
    result depends on how many entries share its batch; chaotic dynamics (MuJoCo contacts) amplify
    that to different returns and falls.  Through fixed chunks an entry's result is the same whichever
    entries run beside it and however many there are (the order inside a chunk does not matter).
    """
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    padded, b = _pad_args(args, in_axes, chunk)
    if b is None:
        return fn(*args)
    total = b + (-b % chunk)
    outs = [fn(*[x if a is None else jax.tree.map(lambda y, a=a, i=i: jax.lax.slice_in_dim(y, i, i + chunk, axis=a), x)
                 for x, a in zip(padded, in_axes)])
            for i in range(0, total, chunk)]

    def join(ax, parts):
        if ax is None or parts[0] is None:
            return parts[0]
        return unpad(jax.tree.map(lambda *ys: jnp.concatenate(ys, axis=ax), *parts), b, ax)

    if isinstance(out_axis, tuple):
        return tuple(join(ax, [o[j] for o in outs]) for j, ax in enumerate(out_axis))
    return join(out_axis, outs)


def shard_batch(tree: PyTree, mesh: Mesh, axis: int = 0, pad: bool = True) -> tuple[PyTree, int]:
    """Place a batch split over the mesh along ``axis``, padded to a multiple of the device count.

    Args:
      tree: leaves ``[B, ...]`` (``axis=0``).
      pad: False refuses a B that is not a multiple of the device count instead of padding.
    Returns:
      ``(sharded, b)``: the placed (padded) batch and the original B.
    """
    n = mesh.devices.size
    if not pad and _size(tree, axis) % n:
        raise ValueError(f"a batch of {_size(tree, axis)} does not split over {n} devices; pad it or change its size")
    tree, b = pad_batch(tree, n, axis)
    return jax.device_put(tree, batch_sharding(mesh, axis)), b


def uncommitted(tree: PyTree) -> PyTree:
    """The pytree with every array committed to one device (``jax.device_put(x, device)``; e.g. the
    MJX ``Data`` of an eager, un-jitted ``env.reset``) replaced by an uncommitted copy.

    A computation over several devices refuses an argument committed to one ("incompatible devices
    for jitted computation"); ``state, obs = uncommitted((state, obs))`` before a sharded CP call.
    """
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)) if isinstance(x, jax.Array) and x.committed else x, tree)


def _spec(axis: int | None, name: str = AXIS) -> P:
    """A batch axis (``in_axes`` style: an int, or ``None`` for replicated) as a ``PartitionSpec``
    over the mesh axis ``name``."""
    return P() if axis is None else P(*([None] * axis), name)


def _batch_axis(mesh: Mesh) -> str:
    """The mesh axis a batch is split over: ``AXIS`` (1-D), ``PROC`` (2-D)."""
    return PROC if PROC in mesh.axis_names else AXIS


def shard_batched(fn: Callable, mesh: Mesh, in_axes: Sequence[int | None], out_axis: Any = 0) -> Callable:
    """``fn`` run on every device on its slice of the batch (``shard_map``; no collectives of its own).

    ``fn`` must treat the entries of its batch independently (a ``vmap`` of single-instance code),
    so that running it per slice equals running it on the whole batch.  On a 2-D mesh
    (:func:`make_mesh_2d`) the batch is split over ``PROC`` and every device of a row gets the row's
    slice: ``fn`` may split its own work over ``DEV`` (collectives over ``DEV``, e.g. a CP with
    ``CPConfig(axis=DEV)``) and must return the same outputs on every device of a row.

    Args:
      in_axes: per positional argument, the batch axis (``0``) or ``None`` (replicated).
      out_axis: the batch axis of the outputs (an int, or a pytree prefix of ints / ``None``).
    """
    name = _batch_axis(mesh)
    out_specs = jax.tree.map(lambda a: _spec(a, name), out_axis, is_leaf=lambda a: a is None)
    in_specs = tuple(_spec(a, name) for a in in_axes)
    return jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)


def call_padded(fn: Callable, mesh: Mesh, args: tuple, in_axes: Sequence[int | None], out_axis: Any = 0) -> Any:
    """Calls a :func:`shard_batched` ``fn`` on a batch of any size: pads the batched arguments to a
    multiple of the batch axis's size (the device count; a 2-D mesh's rows), and drops the padding
    from the outputs (along ``out_axis``)."""
    from cpjax.distributed import gather

    padded, b = _pad_args(args, in_axes, mesh.shape[_batch_axis(mesh)])
    out = gather(fn(*padded))  # over several processes: every process gets the whole batch's outputs
    if b is None:
        return out
    return jax.tree.map(lambda ax, o: o if ax is None else unpad(o, b, ax), out_axis, out, is_leaf=lambda a: a is None)
