"""Read PyTorch and Stable-Baselines3 files as numpy, without executing code from them.

A ``torch.save`` file is a zip: ``<name>/data.pkl`` (a pickle of the object) and
``<name>/data/<key>`` (the raw bytes of each tensor storage).  A pickle may name any importable
global and call it, so ``pickle.load`` of a file from the internet runs whatever the file says.
Here the pickle is read by :class:`_AllowList`, whose ``find_class`` answers only from a fixed table
of *our own* harmless stand-ins (an ``OrderedDict``, a numpy array rebuilt from a storage, a plain
record for an SB3 ``RunningMeanStd``); any other global refuses the file with one line naming it.
Nothing a file names is ever imported.

    state = read_torch("policy.pth")            # {"mlp_extractor.policy_net.0.weight": ndarray, ...}
    obj = read_pickle(data, "vecnormalize.pkl", SB3_VECNORMALIZE)
"""

from __future__ import annotations

import collections
import io
import math
import pickle
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cpjax.checkpoint import CheckpointError

__all__ = ["UnsafeFileError", "Record", "read_torch", "read_torch_bytes", "read_pickle", "SB3_VECNORMALIZE"]


class UnsafeFileError(CheckpointError):
    """A file would run code (or build an object cpjax does not know) when unpickled: refused."""


# ---------------------------------------------------------------------------------- the stand-ins
_STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "BFloat16Storage": "bfloat16", "LongStorage": np.int64, "IntStorage": np.int32,
    "ShortStorage": np.int16, "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
}


class _StorageType:
    """What ``torch.FloatStorage`` and kin stand for: the dtype of a raw storage."""

    def __init__(self, name: str):
        self.name, self.dtype = name, _STORAGE_DTYPES[name]


def _rebuild_tensor(storage: np.ndarray, offset: int, size: tuple, stride: tuple, *_: Any) -> np.ndarray:
    """``torch._utils._rebuild_tensor_v2`` as numpy: a strided view of the storage, copied."""
    size, stride = tuple(int(s) for s in size), tuple(int(s) for s in stride)
    if not size:
        return np.array(storage[offset])
    if min(size) == 0:
        return np.zeros(size, storage.dtype)
    end = offset + 1 + sum((n - 1) * s for n, s in zip(size, stride))
    if offset < 0 or min(stride) < 0 or end > storage.size or math.prod(size) > storage.size:
        raise CheckpointError(f"a tensor of size {size} stride {stride} at offset {offset} overruns its storage "
                              f"of {storage.size} elements")
    item = storage.itemsize
    view = np.lib.stride_tricks.as_strided(storage[offset:], size, tuple(s * item for s in stride))
    return np.array(view)


def _rebuild_parameter(data: np.ndarray, *_: Any) -> np.ndarray:
    return data


class _OrderedDict(collections.OrderedDict):
    """``collections.OrderedDict`` that also takes the ``_metadata`` attribute a state_dict carries."""


class Record:
    """A plain stand-in for an allowed Python object (e.g. SB3's ``RunningMeanStd``): its pickled
    attributes, nothing else; never the class itself.  ``_name`` is the global it stands for."""

    _name = "?"

    def __new__(cls, *_: Any, **__: Any) -> "Record":
        return object.__new__(cls)

    def __init__(self, *_: Any, **__: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        if isinstance(state, tuple) and len(state) == 2 and all(isinstance(s, (dict, type(None))) for s in state):
            state = {**(state[0] or {}), **(state[1] or {})}  # (dict, slots)
        self.__dict__.update(state if isinstance(state, dict) else {"_state": state})

    def __repr__(self) -> str:
        return f"Record({self._name})"


def _stand_in(module: str, name: str) -> type:
    """A ``Record`` class standing for ``module.name`` in a pickle (NEWOBJ needs a real type)."""
    return type(name, (Record,), {"_name": f"{module}.{name}", "__module__": __name__})


def _newobj(cls: Any, *args: Any) -> Record:
    if not (isinstance(cls, type) and issubclass(cls, Record)):
        raise UnsafeFileError(f"copyreg.__newobj__ of {cls!r}: not an allowed class")
    return cls()


def _reconstructor(cls: Any, base: Any, state: Any) -> Record:
    return _newobj(cls)


class _NdarrayType:
    pass


def _np_reconstruct(cls: Any, shape: Any, dtype_code: Any) -> "_NpArray":
    if not isinstance(cls, _NdarrayType):
        raise UnsafeFileError(f"numpy _reconstruct of {cls!r}: only ndarray is allowed")
    return _NpArray()


class _NpArray:
    """An ndarray being unpickled: ``__setstate__`` receives (version, shape, dtype, fortran, bytes)."""

    def __setstate__(self, state: tuple) -> None:
        _, shape, dtype, fortran, raw = state
        dtype = _finish(dtype)
        if not isinstance(dtype, np.dtype) or dtype.hasobject:
            raise UnsafeFileError("a pickled numpy array of Python objects")
        a = np.frombuffer(raw if isinstance(raw, (bytes, bytearray)) else bytes(raw), dtype)
        self.value = a.reshape(shape, order="F" if fortran else "C").copy()


def _np_dtype(code: str, align: bool = False, copy: bool = True) -> "_NpDtype":
    return _NpDtype(code)


class _NpDtype:
    def __init__(self, code: str):
        if not isinstance(code, str) or code[:1] not in "bBiufc?" or "O" in code:
            raise UnsafeFileError(f"numpy dtype {code!r}: only plain numeric dtypes are allowed")
        self.code = code

    def __setstate__(self, state: tuple) -> None:
        self.dtype = np.dtype(self.code).newbyteorder(state[1]) if state[1] in "<>" else np.dtype(self.code)


def _np_scalar(dtype: Any, raw: bytes) -> Any:
    d = _finish(dtype)
    if not isinstance(d, np.dtype) or not isinstance(raw, (bytes, bytearray)):
        raise UnsafeFileError("a numpy scalar that is not a plain number")
    return np.frombuffer(raw, d)[0]


_TORCH = {
    ("collections", "OrderedDict"): _OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    **{("torch", name): _StorageType(name) for name in _STORAGE_DTYPES},
}

# SB3's VecNormalize.save(): the wrapper itself (venv detached), its RunningMeanStd statistics,
# numpy arrays and scalars, and the gymnasium spaces it carries (kept as records, never rebuilt).
_NUMPY = {
    (mod, name): fn
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name, fn in (("_reconstruct", _np_reconstruct), ("scalar", _np_scalar))
} | {("numpy", "ndarray"): _NdarrayType(), ("numpy", "dtype"): _np_dtype,
     ("copyreg", "__newobj__"): _newobj, ("copyreg", "_reconstructor"): _reconstructor}
SB3_VECNORMALIZE = _NUMPY | {
    (mod, name): _stand_in(mod, name)
    for mod, name in [
        ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
        ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
        ("gymnasium.spaces.box", "Box"),
        ("gymnasium.spaces.discrete", "Discrete"),
        # a space's random generator (inert records: no generator is built)
        ("numpy.random._pickle", "__generator_ctor"),
        ("numpy.random._pickle", "__bit_generator_ctor"),
        ("numpy.random._pcg64", "PCG64"),
        ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
        ("numpy.random.bit_generator", "SeedSequence"),
    ]
}


# ------------------------------------------------------------------------------------ the reader
class _AllowList(pickle.Unpickler):
    def __init__(self, data: bytes, name: str, allowed: dict, storages: Callable[[tuple], Any] | None):
        super().__init__(io.BytesIO(data))
        self.name, self.allowed, self.storages = name, allowed, storages

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in self.allowed:
            return self.allowed[(module, name)]
        raise UnsafeFileError(f"{self.name}: refusing to unpickle global '{module}.{name}' (it could run code); "
                              "cpjax reads only tensors, state dicts and SB3 statistics")

    def persistent_load(self, pid: Any) -> Any:
        if self.storages is None:
            raise UnsafeFileError(f"{self.name}: a persistent reference in a plain pickle")
        return self.storages(pid)


def _finish(x: Any, memo: dict | None = None) -> Any:
    """Replace the unpickling stand-ins by what they stand for (ndarrays, dtypes), recursively (a
    shared or cyclic container is converted once)."""
    memo = {} if memo is None else memo
    if id(x) in memo:
        return memo[id(x)]
    if isinstance(x, _NpArray):
        return x.value
    if isinstance(x, _NpDtype):
        return getattr(x, "dtype", np.dtype(x.code))
    if isinstance(x, _NdarrayType):
        raise UnsafeFileError("a bare numpy.ndarray class in a pickle")
    if isinstance(x, dict):
        out = memo[id(x)] = _OrderedDict() if isinstance(x, _OrderedDict) else {}
        for k, v in x.items():
            out[k] = _finish(v, memo)
        return out
    if isinstance(x, list):
        out = memo[id(x)] = []
        out.extend(_finish(v, memo) for v in x)
        return out
    if isinstance(x, tuple):
        return tuple(_finish(v, memo) for v in x)
    if isinstance(x, Record):
        memo[id(x)] = x
        for k, v in list(vars(x).items()):
            x.__dict__[k] = _finish(v, memo)
    return x


def _load(unpickler: "_AllowList", name: str, what: str) -> Any:
    """Run the allow-listed unpickler; every failure is one line naming the file."""
    try:
        return _finish(unpickler.load())
    except CheckpointError as e:
        raise e if str(e).startswith(name) else type(e)(f"{name}: {e}") from None
    except Exception as e:  # a truncated, hand-made or too deeply nested pickle
        raise CheckpointError(f"{name}: not a readable {what} ({type(e).__name__}: {e})") from None


def read_pickle(data: bytes, name: str, allowed: dict) -> Any:
    """Unpickle ``data`` allowing only the globals in ``allowed`` (our stand-ins); ``name`` is the file
    named in errors.  Raises ``UnsafeFileError`` on any other global."""
    return _load(_AllowList(data, name, allowed, None), name, "pickle")


def read_torch_bytes(blob: bytes, name: str) -> Any:
    """A ``torch.save`` zip (bytes) as numpy: tensors become ndarrays, state dicts OrderedDicts."""
    try:
        zf = zipfile.ZipFile(io.BytesIO(blob))
    except zipfile.BadZipFile:
        raise CheckpointError(f"{name}: not a torch.save zip file (the legacy non-zip format is not read)") from None
    pkls = [n for n in zf.namelist() if n.endswith("/data.pkl") and n.count("/") == 1]
    if len(pkls) != 1:
        raise CheckpointError(f"{name}: not a torch.save zip file (no <name>/data.pkl)")
    root = pkls[0][: -len("data.pkl")]
    if zf.namelist().count(root + "byteorder") and zf.read(root + "byteorder").strip() not in (b"little",):
        raise CheckpointError(f"{name}: big-endian tensors are not supported")
    cache: dict[str, np.ndarray] = {}

    def storage(pid: tuple) -> np.ndarray:
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage" and isinstance(pid[1], _StorageType)):
            raise UnsafeFileError(f"{name}: unexpected persistent reference {str(pid)[:80]}")
        _, stype, key, _location, numel = pid
        if key not in cache:
            try:
                raw = zf.read(f"{root}data/{key}")
            except KeyError:
                raise CheckpointError(f"{name}: storage {key} is missing") from None
            if stype.dtype == "bfloat16":
                a = (np.frombuffer(raw, "<u2").astype(np.uint32) << 16).view(np.float32)
            else:
                a = np.frombuffer(raw, np.dtype(stype.dtype).newbyteorder("<"))
            if a.size < int(numel):
                raise CheckpointError(f"{name}: storage {key} holds {a.size} elements, expected {numel}")
            cache[key] = a
        return cache[key]

    return _load(_AllowList(zf.read(pkls[0]), name, _TORCH, storage), name, "torch file")


def read_torch(path: str | Path) -> Any:
    """:func:`read_torch_bytes` of a file on disk."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path} does not exist")
    return read_torch_bytes(path.read_bytes(), str(path))
