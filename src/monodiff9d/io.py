"""File helpers every package uses: atomic writes, safe loads of pickles and torch files, JSON and YAML configs.

* Atomic writes (:func:`atomic_open`, :func:`atomic_write_bytes`, :func:`atomic_write_text`, :func:`save_pickle`,
  :func:`atomic_torch_save`): a temporary file beside the target, then ``os.replace``, so a reader never sees a
  half-written file and an interrupted write leaves the old file as it was.
* Safe loads. Pickles are the lingua franca of the NOCS ecosystem (labels, model points, Mask R-CNN and result
  files), often written by Python 2 research code. Unpickling arbitrary files executes code, so
  :func:`load_pickle` admits only numpy arrays/dtypes/scalars and plain builtin containers; any other global raises
  :class:`UnsafePickleError` naming the file and the rejected global. What the allowed globals may allocate is
  bounded by the file's size (:class:`_RestrictedUnpickler`): a 40-byte pickle cannot ask for ``bytearray(2**58)``
  or a 10^12-element array. Anything else that goes wrong while unpickling (truncation, ``MemoryError``,
  ``OverflowError``, ``RecursionError``, ...) is a ``ValueError`` naming the file. Torch files are read with
  ``torch.load(weights_only=True)`` only (:func:`safe_torch_load`): tensors and plain containers, no code.
* Configs: :func:`read_json`, :func:`read_yaml_config` (the one reader behind every ``--config`` / ``--set``).

The image, depth and text codecs of the dataset layouts are in :mod:`monodiff9d.data.codecs`.
"""

from __future__ import annotations

import codecs
import contextlib
import io
import math
import os
import pickle
import re
import tempfile
import zipfile
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, ClassVar

import numpy as np

if TYPE_CHECKING:  # torch is imported where a torch file is read or written (evaluate-results never loads it)
    import torch


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """A pickle referenced a global outside the allow-list, or asked for more memory than its size allows.

    A ``ValueError`` too, so that every command reports it as one line like any other bad input.
    """


def _numpy_reconstruct() -> Any:
    try:
        from numpy._core.multiarray import _reconstruct  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import _reconstruct
    return _reconstruct


def _numpy_scalar() -> Any:
    try:
        from numpy._core.multiarray import scalar
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import scalar
    return scalar


# (module, name) -> object. Module names of numpy 1 and 2 both appear in real files.
_NUMPY_MODULES = (
    "numpy.core.multiarray",
    "numpy._core.multiarray",
    "numpy.core._multiarray_umath",
    "numpy._core._multiarray_umath",
)
_ALLOWED: dict[tuple[str, str], Any] = {
    **{(m, "_reconstruct"): _numpy_reconstruct() for m in _NUMPY_MODULES},
    **{(m, "scalar"): _numpy_scalar() for m in _NUMPY_MODULES},
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "complex"): complex,
    ("builtins", "slice"): slice,
    ("builtins", "bytearray"): bytearray,
    ("collections", "OrderedDict"): OrderedDict,
    # Protocol-2 pickles written by Python 3 encode bytes payloads as _codecs.encode(str, 'latin1'):
    # a pure function returning bytes, no code is run.
    ("_codecs", "encode"): codecs.encode,
}
_RECONSTRUCT = _numpy_reconstruct()
_SCALAR = _numpy_scalar()
_LATIN1 = frozenset({"latin1", "latin-1", "latin_1", "iso-8859-1", "iso8859-1", "iso_8859_1", "l1"})
#: Bytes a pickle may make its allowed callables allocate: this many times its own size, plus ALLOC_SLACK.
ALLOC_FACTOR = 8
ALLOC_SLACK = 1 << 20


def _call_repr(func: Any, args: tuple) -> str:
    name = getattr(func, "__name__", type(func).__name__)
    try:
        text = ", ".join(repr(a) for a in args)
    except Exception:  # e.g. an int too long to print
        text = "..."
    return f"{name}({text[:80]}{'...' if len(text) > 80 else ''})"


def _array_nbytes(shape: Any, dtype: Any) -> int:
    """Bytes of an array of ``shape`` and ``dtype`` (Python ints: no overflow); ValueError if not a shape."""
    dims = (shape,) if isinstance(shape, (int, np.integer)) else shape
    if not isinstance(dims, (tuple, list)) or not all(
        isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 0 for n in dims
    ):
        raise ValueError(f"array shape {shape!r} is not a tuple of non-negative integers")
    return math.prod(int(n) for n in dims) * np.dtype(dtype).itemsize


class _RestrictedUnpickler(pickle._Unpickler):  # type: ignore[name-defined]  # the pure-Python unpickler
    """The allow-list of :data:`_ALLOWED`, and a bound on what the allowed callables allocate.

    The pure-Python unpickler is used because every call (REDUCE, NEWOBJ, INST/OBJ) and every BUILD
    of an array goes through a method here (the C unpickler calls them internally; its memo is also
    an array a 10-byte pickle can ask to be 32 GiB). Calls whose result size is set by an argument
    (``bytearray(n)``, ``numpy.ndarray(shape)``) are refused; copies (``set(list)``,
    ``bytearray(bytes)``), the arrays numpy reconstructs and their states are charged against a budget
    of :data:`ALLOC_FACTOR` times the pickle's size plus :data:`ALLOC_SLACK`: the data of a real array is
    inside the pickle, so an array that needs more cannot come from that file.
    """

    dispatch: ClassVar[dict[int, Any]] = dict(pickle._Unpickler.dispatch)  # type: ignore[attr-defined]

    def __init__(self, file: Any, source: str, size: int) -> None:
        # latin1 decodes Python 2 str payloads of numpy arrays byte for byte.
        super().__init__(file, encoding="latin1")
        self._source = source
        self._size = size
        self._budget = ALLOC_FACTOR * size + ALLOC_SLACK

    def find_class(self, module: str, name: str) -> Any:
        obj = _ALLOWED.get((module, name))
        if obj is None and module == "numpy.dtypes" and name.endswith("DType"):
            import numpy.dtypes

            obj = getattr(numpy.dtypes, name, None)
        if obj is None:
            raise UnsafePickleError(
                f"{self._source}: refusing to unpickle global '{module}.{name}'; only numpy arrays and "
                "builtin types are allowed in data pickles"
            )
        return obj

    # -- the bound -----------------------------------------------------------------------------------
    def _refuse(self, what: str) -> UnsafePickleError:
        return UnsafePickleError(
            f"{self._source}: refusing {what}; expected a data pickle of numpy arrays and builtins"
        )

    def _charge(self, nbytes: int, what: str) -> None:
        if nbytes > self._budget:
            cap = ALLOC_FACTOR * self._size + ALLOC_SLACK
            raise self._refuse(
                f"{what}: it needs {nbytes} bytes, more than a {self._size}-byte pickle can hold "
                f"(at most {cap} bytes in all)"
            )
        self._budget -= nbytes

    def _check_call(self, func: Any, args: tuple, kwargs: Mapping[str, Any] | None = None) -> None:
        """Refuse or charge a call of an allowed global (``func(*args)`` or ``func.__new__(func, *args)``)."""
        if kwargs:
            raise self._refuse(f"keyword arguments to {getattr(func, '__name__', func)!r}")
        if func is np.ndarray:
            raise self._refuse(
                "numpy.ndarray(shape) (it allocates from a size argument; arrays are rebuilt by _reconstruct)"
            )
        if func is _RECONSTRUCT:
            if len(args) != 3 or args[0] is not np.ndarray:
                raise self._refuse(f"numpy {_call_repr(func, args)} (expected (numpy.ndarray, shape, dtype))")
            self._charge(_array_nbytes(args[1], args[2]), f"a numpy array of shape {args[1]!r:.60}")
        elif func is _SCALAR:
            if args and isinstance(args[0], np.dtype):
                self._charge(args[0].itemsize, f"a numpy scalar of {args[0]}")
        elif func is bytearray:
            ok = not args or (len(args) == 1 and isinstance(args[0], (bytes, bytearray)))
            ok = ok or (len(args) == 2 and isinstance(args[0], str) and str(args[1]).lower() in _LATIN1)
            if not ok:
                raise self._refuse(f"{_call_repr(func, args)} (only a copy of bytes or a latin-1 string; never a size)")
            self._charge(len(args[0]) if args else 0, "a bytearray")
        elif func is codecs.encode:
            if len(args) != 2 or not isinstance(args[0], str) or str(args[1]).lower() not in _LATIN1:
                raise self._refuse(f"_codecs.{_call_repr(func, args)} (only a string to latin-1 bytes)")
            self._charge(len(args[0]), "bytes")
        elif func is set or func is frozenset or func is OrderedDict:
            if len(args) > 1 or (args and not hasattr(args[0], "__len__")):
                raise self._refuse(f"{_call_repr(func, args)} (expected at most one sized collection)")
            self._charge(8 * len(args[0]) if args else 0, f"a {func.__name__}")
        elif func is complex or func is slice or (isinstance(func, type) and issubclass(func, np.dtype)):
            pass  # small, fixed-size results
        else:
            raise self._refuse(f"to call a {type(func).__name__} (only the allowed numpy and builtin types)")

    def load_reduce(self) -> None:
        stack = self.stack
        args = stack.pop()
        func = stack[-1]
        self._check_call(func, args)
        stack[-1] = func(*args)

    dispatch[pickle.REDUCE[0]] = load_reduce

    def load_newobj(self) -> None:
        args = self.stack.pop()
        cls = self.stack.pop()
        self._check_call(cls, args)
        self.append(cls.__new__(cls, *args))

    dispatch[pickle.NEWOBJ[0]] = load_newobj

    def load_newobj_ex(self) -> None:
        kwargs = self.stack.pop()
        args = self.stack.pop()
        cls = self.stack.pop()
        self._check_call(cls, args, kwargs)
        self.append(cls.__new__(cls, *args, **kwargs))

    dispatch[pickle.NEWOBJ_EX[0]] = load_newobj_ex

    def _instantiate(self, klass: Any, args: tuple) -> None:  # INST and OBJ (protocols 0 and 1)
        self._check_call(klass, tuple(args))
        super()._instantiate(klass, args)

    def load_build(self) -> None:
        inst = self.stack[-2]
        if isinstance(inst, np.ndarray):
            state = self.stack[-1]
            if not isinstance(state, tuple) or len(state) not in (4, 5):
                raise ValueError(f"numpy array state is not (version, shape, dtype, is_fortran, data): {state!r:.80}")
            shape, dtype = state[-4], state[-3]
            self._charge(_array_nbytes(shape, dtype), f"a numpy array of shape {shape!r:.60} and dtype {dtype}")
        super().load_build()

    dispatch[pickle.BUILD[0]] = load_build


def _expanded_bytes(root: Any, limit: int) -> int:
    """The bytes ``root`` takes with every shared reference copied out, as ``np.asarray`` copies them, or the first
    total found above ``limit``.

    The unpickler's budget counts each object once, but a pickle refers to an object it already built with a
    2-byte memo reference: a list of a million references to one real mask is a small file that ``np.asarray``
    turns into ``10^6 x 480 x 640`` bytes. Here an object counts each time it is referenced: an array its bytes,
    a number what numpy would store for it (1 byte for a bool, 8 otherwise, 16 for a complex), a string its
    length, a container the sum of its items (keys and values of a dict, the elements of an object array). Each
    distinct object is walked once (its total is memoised), so the cost is linear in the pickle's size; a
    reference cycle (no data pickle has one) counts as 0 where it closes.
    """
    sizes: dict[int, int] = {}
    stack: list[tuple[Any, bool]] = [(root, False)]

    def items(obj: Any) -> Any:
        if isinstance(obj, dict):
            return [*obj.keys(), *obj.values()]
        if isinstance(obj, np.ndarray):
            return obj.ravel().tolist() if obj.dtype.hasobject else ()
        return obj

    while stack:
        obj, done = stack.pop()
        key = id(obj)
        if done:
            total = sum(sizes[id(c)] for c in items(obj))
            sizes[key] = total
            if total > limit:
                return total
            continue
        if key in sizes:
            continue
        if isinstance(obj, (list, tuple, set, frozenset, dict)) or (
            isinstance(obj, np.ndarray) and obj.dtype.hasobject
        ):
            sizes[key] = 0  # while its items are walked: a cycle back to it adds nothing
            stack.append((obj, True))
            stack.extend((c, False) for c in items(obj) if id(c) not in sizes)
        elif isinstance(obj, (np.ndarray, np.generic)):
            sizes[key] = obj.nbytes
        elif isinstance(obj, (str, bytes, bytearray)):
            sizes[key] = len(obj)
        elif isinstance(obj, bool):
            sizes[key] = 1
        elif isinstance(obj, complex):
            sizes[key] = 16
        else:  # int, float, None, slice, dtype: one numpy item
            sizes[key] = 8
        if sizes[key] > limit:
            return sizes[key]
    return sizes[id(root)]


def _check_expansion(obj: Any, source: str, size: int) -> None:
    """Refuse a loaded pickle whose shared references expand beyond what its size can hold (the unpickler's bound,
    :data:`ALLOC_FACTOR` times the size plus :data:`ALLOC_SLACK`), before any caller copies them out."""
    cap = ALLOC_FACTOR * size + ALLOC_SLACK
    total = _expanded_bytes(obj, cap)
    if total > cap:
        raise UnsafePickleError(
            f"{source}: refusing a pickle whose shared references expand to more than {cap} bytes ({total} found "
            f"so far), more than a {size}-byte data pickle can hold; expected numpy arrays and builtins, each "
            "written out"
        )


def load_pickle(path: str | os.PathLike[str]) -> Any:
    """Load a data pickle safely (numpy and builtin types only, allocations bounded by the file's size).

    Raises:
        FileNotFoundError: the file does not exist.
        UnsafePickleError: the pickle references any other global, calls an allowed one in a way that
            allocates from a size argument, or describes more data than it can hold (see
            :class:`_RestrictedUnpickler`); a ``ValueError`` too.
        ValueError: the file is not a readable pickle (truncated, corrupt).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected a pickle)")
    data = path.read_bytes()
    return loads_pickle(data, source=str(path))


def loads_pickle(data: bytes, source: str = "<bytes>") -> Any:
    """:func:`load_pickle` for bytes already in memory.

    Any failure while unpickling (truncation, an unknown opcode, ``MemoryError``, ``OverflowError``,
    ``RecursionError``, ...) is a ``ValueError`` naming ``source``; refusals are :class:`UnsafePickleError`.
    """
    try:
        obj = _RestrictedUnpickler(io.BytesIO(data), source, len(data)).load()
        _check_expansion(obj, source, len(data))
        return obj
    except UnsafePickleError:
        raise
    except Exception as e:  # whatever a corrupt or hostile file makes the unpickler raise
        raise ValueError(
            f"{source}: not a readable pickle ({type(e).__name__}: {str(e)[:200]}); "
            "expected a complete data pickle of numpy arrays and builtin containers"
        ) from e


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open ``path`` for binary writing through a temporary file in the same folder and a rename.

    The body of the ``with`` writes to the yielded file; when it completes, the file is closed and
    renamed over ``path`` (``os.replace``), so a reader never sees a half-written file. If the body
    raises, the temporary file is removed and ``path`` is left untouched. The folder is created if
    needed; the file gets the permissions a plain ``open()`` would give (``0666 & ~umask``). There is
    no fsync: a rename is atomic against concurrent readers and crashes of this process, not against
    a power loss.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The temporary name must not make a legal name illegal: a long name (200 bytes and more) is shortened in it.
    stem = path.name if len(os.fsencode(path.name)) < 200 else f"{path.name[:32]}~"
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates the file 0600; give it the permissions a plain open() would (0666 & ~umask).
        os.fchmod(fd, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_open`): a reader never sees a half-written file."""
    with atomic_open(path) as f:
        f.write(data)


def current_umask() -> int:
    """The process umask (read by setting and restoring it; there is no getter)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def save_pickle(path: str | os.PathLike[str], obj: Any) -> None:
    """Pickle ``obj`` (protocol 4, readable by the safe loader if it holds only numpy/builtins), atomically."""
    atomic_write_bytes(path, pickle.dumps(obj, protocol=4))


def read_json(path: str | os.PathLike[str], expected: str = "a JSON file") -> Any:
    """Parse a JSON file; errors name the file and what was expected."""
    import json

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (expected {expected})")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e}; expected {expected})") from e


def read_yaml_config(
    path: str | os.PathLike[str],
    overrides: Mapping[str, Any] | None = None,
    what: str = "YAML config",
    defaults: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """A YAML config file as a dict, with ``overrides`` (dotted keys, ``{'optim.lr_max': 1e-3}``) applied.

    The one reader behind every ``--config`` / ``--set`` of the command line (pose, depth and segmenter
    training). ``what`` names the expected file in errors. Raises ``FileNotFoundError`` for a missing
    file and ``ValueError`` for invalid YAML, a non-mapping top level, or an override whose parent is
    not a section: a value in the file, or (with ``defaults``, the config's default values as nested
    dicts) a key the file leaves out whose default is a value. With ``defaults``, a section the file
    sets to null is filled from the override alone.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config file (expected a {what})")
    try:
        d = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a mapping at the top level, got {type(d).__name__}")
    for key, value in (overrides or {}).items():
        node: Any = d
        default: Any = defaults
        *parents, leaf = key.split(".")
        for depth, p in enumerate(parents):
            where = ".".join(parents[: depth + 1])
            known = isinstance(default, Mapping) and p in default
            default = default[p] if known else None
            if known and not isinstance(default, Mapping):
                raise ValueError(f"{path}: override {key!r}: {where!r} is not a section (it holds a value)")
            if node.get(p) is None and (p not in node or isinstance(default, Mapping)):
                node[p] = {}
            node = node[p]
            if not isinstance(node, dict):
                raise ValueError(f"{path}: override {key!r}: {where!r} is not a section (it holds {node!r:.40})")
        node[leaf] = value
    return d


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> Path:
    """``torch.save`` through :func:`atomic_open` (a temporary file beside ``path``, then ``os.replace`` over it);
    returns ``path``. A failed write raises ``OSError`` naming ``path``."""
    import torch

    path = Path(path)
    try:
        with atomic_open(path) as f:
            torch.save(obj, f)
    except RuntimeError as e:
        # torch's zip writer reports a failed write (a full disk, a lost mount) as a RuntimeError that hides the
        # OS error; the temporary file is already removed by atomic_open.
        raise OSError(f"{path}: could not write the file ({e}); is the disk full?") from e
    return path


def safe_torch_load(
    path: str | os.PathLike[str], map_location: str | torch.device | None = "cpu", *, mmap: bool = False
) -> Any:
    """``torch.load(..., weights_only=True)`` with errors that name the file.

    Args:
        mmap: memory-map the file (zip-format files only; ignored otherwise), so parts of it that are
            never used (e.g. an optimiser state) are never read into memory.
    Raises:
        FileNotFoundError: no such file.
        ValueError: not a torch file, or it holds objects other than tensors and plain containers
            (which ``weights_only`` refuses to unpickle: no code runs on load, and no unsafe fallback
            is offered).
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True, mmap=mmap and zipfile.is_zipfile(path))
    except Exception as e:  # UnpicklingError, RuntimeError, EOFError ... depending on the damage
        raise ValueError(f"{path}: not a checkpoint that loads safely ({_load_error(e)})") from e


def _load_error(e: Exception) -> str:
    """One line for a failed ``torch.load``: torch's weights-only message is a page of advice to load the file
    unsafely, which is exactly what must not happen; its one useful line is the reason after
    ``WeightsUnpickler error:`` (e.g. ``Unsupported global: GLOBAL posix.system``)."""
    text = str(e)
    m = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    if m:
        reason = m.group(1).split(" Please use")[0].strip()  # drop the advice to allow-list the global
        return f"refused by torch.load(weights_only=True), nothing in it was run: {reason}"
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    first = first.split(". ")[0]  # torch's first sentence says what broke; the rest is advice
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def float32_state_dict(state: Mapping[str, Any], path: str | os.PathLike[str]) -> dict[str, Any]:
    """A network's weights as the networks compute: every floating tensor as float32 (a file saved in float16,
    bfloat16 or float64 is cast, not refused: to float32 is exact from the half types and rounds from float64), and
    finite (a NaN or infinite weight makes every output NaN, so it is refused here, naming the file and the tensor,
    rather than failing later in a solver).

    Raises:
        ValueError: a value that is not a tensor, or a non-finite floating tensor (naming ``path`` and the key).
    """
    import torch

    out: dict[str, Any] = {}
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"{path}: weight {key!r} is a {type(value).__name__}, not a tensor")
        if value.is_floating_point() or value.is_complex():
            if value.is_complex():
                raise ValueError(f"{path}: weight {key!r} is complex ({value.dtype}); expected real numbers")
            value = value.to(torch.float32)
            if not bool(torch.isfinite(value).all()):
                bad = int((~torch.isfinite(value)).sum())
                raise ValueError(
                    f"{path}: weight {key!r} holds {bad} non-finite value(s) (NaN or inf); the file is damaged"
                )
        out[key] = value
    return out
