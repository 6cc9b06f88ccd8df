"""Restricted, bounded unpickling of RLBench's pickles (``low_dim_obs.pkl``, ``variation_*.pkl``).

RLBench's two classes map to plain stand-ins (:class:`RLBenchDemo`, :class:`RLBenchObservation`); a few
numpy and standard-library reconstructors are allowed, through wrappers that check sizes before they
allocate; anything else is refused with the class named. Python's pure-Python unpickler is used (the C
one cannot be hooked per opcode) so every opcode is counted, and every file is bounded by the ``MAX_*``
limits below: no allowed type can become a memory bomb. :func:`load_pickle` turns every failure into
one :class:`DataError` line naming the file.
"""

from __future__ import annotations

import importlib
import io
import math
import pickle
import re
import struct
from pathlib import Path

import numpy as np

from act3d.data.schema import DataError

# Limits on one file. Real RLBench files sit far below them (an episode's low_dim_obs.pkl is a few MB).
MAX_PICKLE_BYTES = 256 << 20  # size of one .pkl file (it is read whole into memory)
MAX_PICKLE_ELEMENTS = 2_000_000  # opcodes run + attributes and object-array items copied, per .pkl
MAX_ARRAY_BYTES = 64 << 20  # logical size of one array, scalar or bytes made while unpickling
MAX_DECODED_BYTES = 512 << 20  # sum of those sizes over one .pkl
MAX_DEPTH = 16  # containers nested in one another in a loaded .pkl (a real Demo nests about 5)


class RLBenchDemo:
    """Stand-in for ``rlbench.demo.Demo``: a list of observations in ``_observations``."""


class RLBenchObservation:
    """Stand-in for ``rlbench.backend.observation.Observation`` (attributes restored from the pickle)."""


_CLASSES = {
    ("rlbench.demo", "Demo"): RLBenchDemo,
    ("rlbench.backend.observation", "Observation"): RLBenchObservation,
}
_STAND_INS = tuple(_CLASSES.values())
# Globals a numpy / RLBench pickle names -> the _BoundedUnpickler method that replaces it (None: the
# object itself, which may be passed as an argument but never called).
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"): "_reconstruct",
    ("numpy.core.multiarray", "scalar"): "_scalar",
    ("numpy.core.numeric", "_frombuffer"): "_frombuffer",
    ("numpy", "dtype"): "_dtype",
    ("copyreg", "_reconstructor"): "_reconstructor",
    ("_codecs", "encode"): "_encode",  # protocol-2 pickles encode bytes through it
    ("numpy", "ndarray"): None,
    ("builtins", "object"): None,
}
_PY2_MODULES = {"copy_reg": "copyreg", "__builtin__": "builtins"}  # names protocol 0-2 pickles use
_KEY_TYPES = (str, bytes, bool, type(None))  # dict keys / set items with a randomised or fixed hash
# numpy's reconstructors, found through numpy's own pickling (numpy 1 and 2 keep them in different modules)
_NP_RECONSTRUCT = np.ndarray((0,)).__reduce__()[0]
_NP_SCALAR = np.float64(0).__reduce__()[0]
_NP_FROMBUFFER = np.zeros(1).__reduce_ex__(5)[0]


def _limit(what: str, size: int, limit: int) -> None:
    if size > limit:
        raise pickle.UnpicklingError(f"{what} is {size:,} bytes, over the limit of {limit:,}")


def _check_key(key) -> None:
    """Refuse keys whose hashes an attacker can make collide (e.g. huge ints): dicts stay O(1)."""
    if not (isinstance(key, _KEY_TYPES) or (type(key) is int and -(2**31) <= key < 2**31)):
        raise pickle.UnpicklingError(f"dict key / set item of type {type(key).__name__} is not allowed")


def _shape(shape) -> tuple[int, ...]:
    if not isinstance(shape, tuple) or len(shape) > 32 or not all(type(s) is int and s >= 0 for s in shape):
        raise pickle.UnpicklingError("array shape must be a tuple of at most 32 non-negative ints")
    return shape


class _BoundedUnpickler(pickle._Unpickler):
    """The pure-Python unpickler with every opcode counted and every call, object creation and BUILD
    checked (the C unpickler cannot be hooked per opcode). Limits: the ``MAX_*`` constants."""

    def __init__(self, data: bytes):
        super().__init__(io.BytesIO(data))
        self._elements = 0
        self._decoded = 0
        self._unbuilt: dict[int, object] = {}  # id -> array / dtype made here, waiting for its BUILD
        self._calls = {key: getattr(self, m) for key, m in _ALLOWED.items() if m}

    def _count(self, n: int) -> None:
        self._elements += n
        if self._elements > MAX_PICKLE_ELEMENTS:
            raise pickle.UnpicklingError(f"more than {MAX_PICKLE_ELEMENTS:,} elements")

    def _charge(self, what: str, nbytes: int) -> None:
        _limit(what, nbytes, MAX_ARRAY_BYTES)
        self._decoded += nbytes
        _limit("the decoded data", self._decoded, MAX_DECODED_BYTES)

    def find_class(self, module: str, name: str):
        if (module, name) in _CLASSES:
            return _CLASSES[module, name]
        canonical = module.replace("numpy._core", "numpy.core", 1)  # pickles written by numpy >= 2
        canonical = _PY2_MODULES.get(canonical, canonical)
        if (canonical, name) in self._calls:
            return self._calls[canonical, name]
        if (canonical, name) in _ALLOWED:
            return getattr(importlib.import_module(canonical), name)
        raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name} (not an RLBench or numpy type)")

    # --- the allowed callables, checked before they allocate ---

    def _array_dtype(self, dtype) -> np.dtype:
        if isinstance(dtype, np.dtype):
            return dtype  # made by self._dtype
        if isinstance(dtype, bytes | str) and dtype in (b"b", "b"):  # numpy's placeholder in _reconstruct
            return np.dtype("b")
        raise pickle.UnpicklingError(f"array dtype must be a numpy dtype, got {type(dtype).__name__}")

    def _reconstruct(self, subtype, shape, dtype):
        if subtype is not np.ndarray:
            raise pickle.UnpicklingError("_reconstruct may only make numpy.ndarray")
        dtype = self._array_dtype(dtype)
        self._charge(f"array {_shape(shape)}", math.prod(shape) * dtype.itemsize)
        arr = _NP_RECONSTRUCT(np.ndarray, shape, dtype)
        self._unbuilt[id(arr)] = arr
        return arr

    def _scalar(self, dtype, data=None):
        if not isinstance(dtype, np.dtype):
            raise pickle.UnpicklingError("scalar needs a numpy dtype")
        if dtype.hasobject:
            if dtype != np.dtype("O"):
                raise pickle.UnpicklingError(f"scalar of dtype {dtype} is not allowed")
        elif not isinstance(data, bytes) or len(data) != dtype.itemsize:
            raise pickle.UnpicklingError(f"scalar of dtype {dtype} needs exactly {dtype.itemsize} bytes")
        self._charge(f"scalar {dtype}", dtype.itemsize)
        return _NP_SCALAR(dtype, data)

    def _frombuffer(self, buf, dtype, shape, order):
        if not isinstance(buf, bytes | bytearray) or not isinstance(dtype, np.dtype) or dtype.hasobject:
            raise pickle.UnpicklingError("_frombuffer needs bytes and a non-object numpy dtype")
        if order not in ("C", "F") or len(buf) != math.prod(_shape(shape)) * dtype.itemsize:
            raise pickle.UnpicklingError(
                f"_frombuffer: {len(buf)} bytes do not fill an array {shape} {dtype}"
            )
        self._charge(f"array {shape}", len(buf))
        return _NP_FROMBUFFER(buf, dtype, shape, order)

    def _dtype(self, spec, align=False, _copy=True):
        if not isinstance(spec, str) or not re.fullmatch(r"[biufcOSUV]\d{0,9}", spec) or align not in (0, 1):
            raise pickle.UnpicklingError(
                f"dtype {spec!r} is not allowed (plain numeric, str, bytes or object)"
            )
        dtype = np.dtype(spec, bool(align), True)  # always a copy: BUILD must never touch numpy's own
        _limit(f"dtype {spec}", dtype.itemsize, MAX_ARRAY_BYTES)
        self._unbuilt[id(dtype)] = dtype
        return dtype

    def _reconstructor(self, cls, base, state):
        if not any(cls is c for c in _STAND_INS) or base is not object or state is not None:
            raise pickle.UnpicklingError("copyreg._reconstructor may only make RLBench objects")
        return object.__new__(cls)

    def _encode(self, text, encoding="utf-8", errors="strict"):
        if not isinstance(text, str) or encoding not in ("latin1", "latin-1") or errors != "strict":
            raise pickle.UnpicklingError("_codecs.encode is only allowed as str -> latin1 bytes")
        self._charge("bytes", len(text))
        return text.encode("latin1")

    # --- opcodes that call, create, build or hash ---

    def load_reduce(self):
        args = self.stack.pop()
        func = self.stack[-1]
        if not isinstance(args, tuple):
            raise pickle.UnpicklingError("call arguments must be a tuple")
        if any(func is f for f in self._calls.values()):
            self.stack[-1] = func(*args)
        else:
            self.stack[-1] = self._create(func, args)

    def _create(self, cls, args):
        """An RLBench stand-in (no arguments): the only object made by calling a class."""
        if not any(cls is c for c in _STAND_INS) or args:
            raise pickle.UnpicklingError(f"refusing to create {getattr(cls, '__name__', type(cls).__name__)}")
        return object.__new__(cls)

    def load_newobj(self):
        args = self.stack.pop()
        self.stack[-1] = self._create(self.stack[-1], args)

    def load_newobj_ex(self):
        kwargs = self.stack.pop()
        args = self.stack.pop()
        self.stack[-1] = self._create(self.stack[-1], args or kwargs)

    def _instantiate(self, klass, args):  # INST and OBJ
        self.append(self._create(klass, args))

    def load_build(self):
        state = self.stack.pop()
        inst = self.stack[-1]
        if isinstance(inst, _STAND_INS):
            if isinstance(state, tuple) and len(state) == 2 and state[1] is None:
                state = state[0]
            if not isinstance(state, dict) or not all(type(k) is str for k in state):
                raise pickle.UnpicklingError("RLBench object state must be a dict with str keys")
            self._count(len(state))
            vars(inst).update(state)
        elif self._unbuilt.pop(id(inst), None) is not inst:
            raise pickle.UnpicklingError(f"refusing to set the state of {type(inst).__name__}")
        elif isinstance(inst, np.dtype):
            self._build_dtype(inst, state)
        else:
            self._build_array(inst, state)

    def _build_dtype(self, dtype: np.dtype, state) -> None:
        endian = state[1] if isinstance(state, tuple) and len(state) > 1 else None
        expected = dtype.newbyteorder(endian).__reduce__()[2] if endian in ("<", ">", "|", "=") else None
        if type(state) is not tuple or expected is None or state != expected:
            raise pickle.UnpicklingError(f"dtype {dtype}: unexpected state (only a byte order may be set)")
        dtype.__setstate__(state)

    def _build_array(self, arr: np.ndarray, state) -> None:
        if type(state) is tuple and len(state) == 4:
            state = (1, *state)
        if type(state) is not tuple or len(state) != 5 or state[0] != 1 or not isinstance(state[2], np.dtype):
            raise pickle.UnpicklingError("array state must be (1, shape, dtype, is_fortran, data)")
        _, shape, dtype, _fortran, data = state
        n = math.prod(_shape(shape))
        self._charge(f"array {shape} {dtype}", n * dtype.itemsize)
        if dtype.hasobject:
            if dtype != np.dtype("O") or type(data) is not list or len(data) != n:
                raise pickle.UnpicklingError(f"object array {shape} needs a list of {n} items")
            self._count(n)
        elif not isinstance(data, bytes | bytearray) or len(data) != n * dtype.itemsize:
            raise pickle.UnpicklingError(f"array {shape} {dtype} needs exactly {n * dtype.itemsize} bytes")
        arr.__setstate__(state)

    def load_put(self):
        index = self.readline()[:-1]
        if not index.isdigit() or int(index) >= 2**32:
            raise pickle.UnpicklingError("PUT index must be an int below 2**32")
        self.memo[int(index)] = self.stack[-1]

    def load_dict(self):
        items = self.pop_mark()
        self.append({})
        self._set_items(items)

    def load_setitem(self):
        value = self.stack.pop()
        key = self.stack.pop()
        self._set_items([key, value])

    def load_setitems(self):
        self._set_items(self.pop_mark())

    def _set_items(self, items: list) -> None:
        target = self.stack[-1]
        if type(target) is not dict or len(items) % 2:
            raise pickle.UnpicklingError("SETITEM(S) needs a dict and key, value pairs")
        for i in range(0, len(items), 2):
            _check_key(items[i])
            target[items[i]] = items[i + 1]

    def load_additems(self):
        items = self.pop_mark()
        if type(self.stack[-1]) is not set:
            raise pickle.UnpicklingError("ADDITEMS needs a set")
        for item in items:
            _check_key(item)
        self.stack[-1].update(items)

    def load_frozenset(self):
        items = self.pop_mark()
        for item in items:
            _check_key(item)
        self.append(frozenset(items))

    def load_append(self):
        value = self.stack.pop()
        self._extend([value])

    def load_appends(self):
        self._extend(self.pop_mark())

    def _extend(self, items: list) -> None:
        if type(self.stack[-1]) is not list:
            raise pickle.UnpicklingError("APPEND(S) needs a list")
        self.stack[-1].extend(items)

    def load_bytearray8(self):  # pickle's own allocates the declared length before reading
        (n,) = struct.unpack("<Q", self.read(8))
        _limit("bytearray", n, MAX_ARRAY_BYTES)
        data = self.read(n)
        if len(data) != n:
            raise pickle.UnpicklingError("pickle data was truncated")
        self.append(bytearray(data))

    def _refuse(self):
        raise pickle.UnpicklingError("extension codes are not allowed")


class _Dispatch(dict):
    def __missing__(self, code):
        raise pickle.UnpicklingError(f"invalid opcode {code:#04x}")


def _counted(handler):
    def run(self):
        self._count(1)
        handler(self)

    return run


_OVERRIDES = {
    pickle.REDUCE: _BoundedUnpickler.load_reduce,
    pickle.NEWOBJ: _BoundedUnpickler.load_newobj,
    pickle.NEWOBJ_EX: _BoundedUnpickler.load_newobj_ex,
    pickle.BUILD: _BoundedUnpickler.load_build,
    pickle.PUT: _BoundedUnpickler.load_put,
    pickle.DICT: _BoundedUnpickler.load_dict,
    pickle.SETITEM: _BoundedUnpickler.load_setitem,
    pickle.SETITEMS: _BoundedUnpickler.load_setitems,
    pickle.ADDITEMS: _BoundedUnpickler.load_additems,
    pickle.FROZENSET: _BoundedUnpickler.load_frozenset,
    pickle.APPEND: _BoundedUnpickler.load_append,
    pickle.APPENDS: _BoundedUnpickler.load_appends,
    pickle.BYTEARRAY8: _BoundedUnpickler.load_bytearray8,
    pickle.EXT1: _BoundedUnpickler._refuse,
    pickle.EXT2: _BoundedUnpickler._refuse,
    pickle.EXT4: _BoundedUnpickler._refuse,
}
_BoundedUnpickler.dispatch = _Dispatch(
    {code: _counted(handler) for code, handler in pickle._Unpickler.dispatch.items()}
    | {op[0]: _counted(handler) for op, handler in _OVERRIDES.items()}
)


def _check_depth(root) -> None:
    """Refuse reference cycles and containers nested deeper than MAX_DEPTH (each object visited once)."""

    def children(obj):
        if isinstance(obj, list | tuple | set | frozenset):
            return obj
        if isinstance(obj, dict):
            return [*obj.keys(), *obj.values()]
        if isinstance(obj, _STAND_INS):
            return list(vars(obj).values())
        if isinstance(obj, np.ndarray) and obj.dtype.hasobject:
            return obj.ravel().tolist()
        return None

    height: dict[int, int] = {}  # id -> levels of containers from that object down
    path: list[list] = []  # [object, iterator over its children, max height below it so far]
    on_path: set[int] = set()

    def enter(obj) -> None:
        kids = children(obj)
        if kids is None:
            return
        if id(obj) in on_path:
            raise pickle.UnpicklingError("reference cycle")
        if id(obj) in height:
            below = height[id(obj)]
        else:
            if len(path) >= MAX_DEPTH:
                raise pickle.UnpicklingError(f"objects nested deeper than {MAX_DEPTH} levels")
            path.append([obj, iter(kids), 0])
            on_path.add(id(obj))
            return
        if len(path) + below > MAX_DEPTH:
            raise pickle.UnpicklingError(f"objects nested deeper than {MAX_DEPTH} levels")
        path[-1][2] = max(path[-1][2], below)

    enter(root)
    while path:
        frame = path[-1]
        kid = next(frame[1], _END)
        if kid is not _END:
            enter(kid)
            continue
        path.pop()
        on_path.discard(id(frame[0]))
        height[id(frame[0])] = frame[2] + 1
        if path:
            path[-1][2] = max(path[-1][2], frame[2] + 1)


_END = object()
_PICKLE_ERRORS = (
    pickle.UnpicklingError,
    EOFError,
    AttributeError,
    ImportError,
    TypeError,
    ValueError,
    LookupError,
    struct.error,
    OverflowError,
)


def first_line(err: Exception) -> str:
    return str(err).splitlines()[0] if str(err).strip() else type(err).__name__


def load_pickle(path: Path, where: str):
    """Unpickle an RLBench file with the restricted, bounded unpickler; errors name ``where`` and the file."""
    if path.exists() and not path.is_file():
        raise DataError(f"{where}: cannot read {path}: not a regular file")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_PICKLE_BYTES + 1)
    except FileNotFoundError:
        raise DataError(f"{where}: missing {path.name} ({path})") from None
    except OSError as err:
        raise DataError(f"{where}: cannot read {path}: {err.strerror or err}") from None
    try:
        _limit("the file", len(data), MAX_PICKLE_BYTES)
        obj = _BoundedUnpickler(data).load()
        _check_depth(obj)
        return obj
    except _PICKLE_ERRORS as err:
        raise DataError(f"{where}: cannot read {path}: {first_line(err)}") from None
