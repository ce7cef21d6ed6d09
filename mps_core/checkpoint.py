"""Restart checkpoints: a nested state dict stored exactly in one HDF5 file, written atomically.

The state is what the driver's ``Simulation.state_dict()`` returns, stored as is: a nested
mapping of str keys to numpy arrays, Python scalars (bool, int, float, str, None), numpy
scalars, lists and tuples, and further mappings, e.g.::

    {"time": 1.25, "step": 5000, "dt": 2.5e-4, "rng": None,
     "particles": {"x": (n, d) float64, "v": ..., "p": ..., "n": ..., "kind": int8,
                   "body": int32, "gid": int64},
     "extra": {"u_star": (n, d) float64, ...},     # Particles.extra: follows "particles"
     "params": {"g": (0.0, -9.81), "scheme": "emps", "dt": None, ...},
     "counters": {"collisions": 12, "rebuilds": 3, "skin_bound": 0.0012}}

File layout (HDF5): the state lives under the group ``/state``. A mapping is a group; an
array is a dataset with its dtype, shape and bytes unchanged (float64 bit for bit; only
lossless filters, and only on request); a scalar is an attribute of its group. A list or
tuple of only floats, only ints or only bools (rectangular) is a dataset and comes back as
a list or tuple of Python numbers; any other list or tuple (mixed ints and floats, strings,
None, dicts) is JSON text in an attribute, which keeps every element's type (a tuple comes
back as tuples at every level). The dataset ``/manifest`` (JSON) lists every item in order
with its path, kind, type, dtype, shape and the sha256 of its bytes; the root attributes hold
``format``, ``format_version``, ``checksum`` (sha256 of the manifest text),
``checksum_algorithm`` and ``created``. :func:`read_checkpoint` recomputes every hash and
refuses a file whose bytes differ, naming the file and the item.

Particle order: a group holding a 1-D integer array ``gid`` is a *particle group*. Its arrays
(and those of its subgroups, and of the groups that follow it: by default a top-level
``extra`` follows a top-level ``particles``, the layout of ``Simulation.state_dict()``) whose
first dimension equals ``len(gid)`` are stored sorted by gid, so that a restart on another
MPI rank count can read contiguous gid ranges. The permutation is stored as well
(``/state/<group>/__order__``, only when the arrays were not sorted already) and
:func:`read_checkpoint` restores the in-memory order by default, so that a restart repeats
the uninterrupted run exactly (the Direct search's stable counting sort depends on the order
it starts from). ``read_checkpoint(path, order="gid")`` returns the per-particle arrays in
gid order instead.

Writes go through :func:`tsunami_io.atomic.atomic_output`: the file appears under its name
only once complete; an exception (or a kill) during the write leaves the previous
checkpoint at that path untouched.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from mps_core.io import gid_order  # the one definition of the particle sort
from tsunami_io.atomic import atomic_output

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_FORMAT_VERSION", "CheckpointError",
           "write_checkpoint", "read_checkpoint", "checkpoint_info"]

CHECKPOINT_FORMAT = "mps_core.checkpoint"
CHECKPOINT_FORMAT_VERSION = 1
_MANIFEST = "manifest"
_STATE = "state"
_ORDER = "__order__"
_ARRAY_KINDS = "biufcS"  # bool, int, uint, float, complex, fixed-length bytes
_JSON_MAX = 32_000  # bytes of JSON in one attribute (HDF5 compact attributes stop at 64 KiB)
#: the layout of Simulation.state_dict(): Particles.extra sits beside the particle arrays
DEFAULT_FOLLOWERS = {"particles": ("extra",)}


class CheckpointError(ValueError):
    """A checkpoint that cannot be read back exactly: missing, truncated, corrupted, foreign."""


# -- hashing ------------------------------------------------------------------------------

def _contiguous(a: np.ndarray) -> np.ndarray:
    """C-contiguous ``a``, keeping 0-d arrays 0-d (np.ascontiguousarray makes them 1-d)."""
    return a if a.flags.c_contiguous else np.array(a, order="C")


def _array_bytes(a: np.ndarray) -> np.ndarray:
    """The bytes of ``a`` in C order, as a flat uint8 view (no copy when contiguous)."""
    return _contiguous(a).reshape(-1).view(np.uint8)


def _scalar_bytes(tag: str, value: Any) -> bytes:
    """Canonical bytes of a scalar for hashing (independent of numpy's repr)."""
    if tag == "float":
        return struct.pack("<d", value)
    if tag == "bool":
        return b"1" if value else b"0"
    if tag == "int":
        return str(value).encode()
    if tag in ("str", "json"):
        return value.encode("utf-8")
    if tag == "none":
        return b""
    arr = np.asarray(value)  # numpy scalar
    return arr.dtype.str.encode() + arr.tobytes()


def _hash(path: str, kind: str, payload: bytes | np.ndarray, meta: str) -> str:
    h = hashlib.sha256()
    h.update(f"{path}\0{kind}\0{meta}\0".encode())
    h.update(payload)
    return h.hexdigest()


# -- flattening ---------------------------------------------------------------------------

def _check_key(key: Any, where: str) -> str:
    if not isinstance(key, str) or not key or "/" in key or key in (".", "..") \
            or key.startswith("__"):
        raise TypeError(f"checkpoint key {key!r} at '{where or '/'}' must be a non-empty str "
                        "without '/', not '.', '..' or starting with '__'")
    return key


def _leaf_types(seq: Any) -> set[type]:
    """Types of the non-sequence elements of a (nested) list or tuple."""
    out: set[type] = set()
    for v in seq:
        out |= _leaf_types(v) if isinstance(v, list | tuple) else {type(v)}
    return out


def _to_tuples(v: Any) -> Any:
    return tuple(_to_tuples(e) for e in v) if isinstance(v, list | tuple) else v


def _classify(value: Any, path: str) -> tuple[str, Any, dict]:
    """(kind, value to store, manifest fields) of one state item; raises TypeError."""
    if isinstance(value, Mapping):
        return "group", value, {}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _ARRAY_KINDS:
            raise TypeError(f"checkpoint item '{path}': arrays of dtype {value.dtype} cannot be "
                            "stored (numbers, bools or fixed-length bytes only)")
        return "array", value, {}
    if isinstance(value, list | tuple):
        container = {"container": type(value).__name__}
        leaves = _leaf_types(value)
        if leaves in ({float}, {int}, {bool}):
            try:
                arr = np.array(value)
            except (ValueError, OverflowError):  # ragged, or ints beyond 64 bits
                arr = None
            if arr is not None and arr.dtype.kind in "biuf" and arr.dtype != object:
                return "array", arr, container
        try:
            text = json.dumps(value)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"checkpoint item '{path}': a {type(value).__name__} is stored "
                            f"only when JSON can encode it: {exc}") from None
        if len(text) > _JSON_MAX:
            raise TypeError(f"checkpoint item '{path}': a mixed {type(value).__name__} of "
                            f"{len(text)} bytes of JSON; store large data as numpy arrays")
        return "scalar", text, {"type": "json", **container}
    if isinstance(value, np.generic):  # before float: np.float64 subclasses float
        if value.dtype.kind not in "biufc":
            raise TypeError(f"checkpoint item '{path}': cannot store a numpy {value.dtype}")
        return "scalar", value, {"type": "numpy", "dtype": value.dtype.str}
    if isinstance(value, bool):
        return "scalar", value, {"type": "bool"}
    if isinstance(value, int):
        if not -(2**63) <= value < 2**63:
            raise TypeError(f"checkpoint item '{path}': int {value} does not fit in 64 bits")
        return "scalar", value, {"type": "int"}
    if isinstance(value, float):
        return "scalar", value, {"type": "float"}
    if isinstance(value, str):
        return "scalar", value, {"type": "str"}
    if value is None:
        return "scalar", None, {"type": "none"}
    raise TypeError(f"checkpoint item '{path}': cannot store a {type(value).__name__}")


def _lookup(state: Mapping, path: str) -> Any:
    node: Any = state
    for part in path.split("/") if path else []:
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def _particle_groups(state: Mapping,
                     groups: Mapping[str, Sequence[str]] | Sequence[str] | None
                     ) -> dict[str, tuple[str, ...]]:
    """{particle group path: follower group paths}."""
    if groups is None:
        found: dict[str, tuple[str, ...]] = {}

        def walk(mapping: Mapping, prefix: str) -> None:
            gid = mapping.get("gid")
            if isinstance(gid, np.ndarray) and gid.ndim == 1 and gid.dtype.kind in "iu":
                found[prefix] = ()
            for key, value in mapping.items():
                if isinstance(value, Mapping) and isinstance(key, str):
                    walk(value, f"{prefix}/{key}" if prefix else key)

        walk(state, "")
        for owner, followers in DEFAULT_FOLLOWERS.items():
            if owner in found:
                found[owner] = tuple(f for f in followers
                                     if isinstance(_lookup(state, f), Mapping))
        return found
    if not isinstance(groups, Mapping):
        groups = {g: () for g in groups}
    out = {}
    for owner, followers in groups.items():
        owner = owner.strip("/")
        gid = _lookup(state, owner)
        gid = gid.get("gid") if isinstance(gid, Mapping) else None
        if not (isinstance(gid, np.ndarray) and gid.ndim == 1 and gid.dtype.kind in "iu"):
            raise TypeError(f"particle group '{owner}' needs a 1-D integer array 'gid'")
        out[owner] = tuple(f.strip("/") for f in followers)
    return out


def _flatten(state: Mapping, groups: Mapping[str, Sequence[str]] | Sequence[str] | None
             ) -> tuple[list[dict], dict[str, np.ndarray]]:
    """Manifest items in order (particle groups first) and the gid array of each group."""
    if not isinstance(state, Mapping):
        raise TypeError(f"a checkpoint state must be a mapping, got {type(state).__name__}")
    owners = _particle_groups(state, groups)
    gids = {g: (_lookup(state, g) if g else state)["gid"] for g in owners}
    owner_of = {g: g for g in owners}
    for g, followers in owners.items():
        for f in followers:
            owner_of.setdefault(f, g)
    items: list[dict] = [{"path": g, "kind": "particles"} for g in owners]

    def walk(mapping: Mapping, prefix: str, owner: str | None) -> None:
        for key, value in mapping.items():
            key = _check_key(key, prefix)
            path = f"{prefix}/{key}" if prefix else key
            kind, value, meta = _classify(value, path)
            item = {"path": path, "kind": kind, "value": value, **meta}
            items.append(item)
            if kind == "group":
                walk(value, path, owner_of.get(path, owner))
            elif (kind == "array" and owner is not None and "container" not in meta
                  and value.ndim >= 1 and value.shape[0] == gids[owner].shape[0]):
                item["owner"] = owner

    walk(state, "", owner_of.get(""))
    return items, gids


# -- writing ------------------------------------------------------------------------------

def write_checkpoint(path: str | os.PathLike[str], state: Mapping, *,
                     particle_groups: Mapping[str, Sequence[str]] | Sequence[str] | None = None,
                     compression: str | None = None) -> Path:
    """Store ``state`` (a nested dict, see the module docstring) exactly in ``path``.

    ``particle_groups`` names the groups that hold a ``gid`` array, optionally with the
    groups whose per-particle arrays share their order: ``{"particles": ("extra",)}`` (the
    default: every group with a 1-D integer ``gid``, plus that rule). ``compression``
    ("gzip" or "lzf", lossless) trades write time for size. The whole state is checked before
    anything touches the disk (an unstorable item raises ``TypeError`` naming its path), and
    the file appears under ``path`` only once complete.
    """
    if compression not in (None, "gzip", "lzf"):
        raise ValueError(f"compression must be None, 'gzip' or 'lzf', got {compression!r}")
    items, gids = _flatten(state, particle_groups)
    orders: dict[str, np.ndarray | None] = {}
    for g, gid in gids.items():
        order = gid_order(gid)
        ordered = gid if order is None else gid[order]
        if ordered.size > 1 and not bool(np.all(ordered[1:] > ordered[:-1])):
            raise ValueError(f"particle group '{g or '/'}': gids are not unique")
        orders[g] = None if order is None else order.astype(np.int64)
    target = Path(path)
    manifest = []
    with atomic_output(target) as tmp, h5py.File(tmp, "w") as f:
        root = f.create_group(_STATE)
        for item in items:
            p, kind = item["path"], item["kind"]
            parent_path, _, name = p.rpartition("/")
            entry = {k: v for k, v in item.items() if k != "value"}
            if kind == "particles":
                order = orders[p]
                entry["sorted"] = order is None
                if order is not None:
                    (root.require_group(p) if p else root).create_dataset(_ORDER, data=order)
                    entry["sha256"] = _hash(p, kind, _array_bytes(order), "")
            elif kind == "group":
                root.require_group(p)
            elif kind == "scalar":
                parent = root.require_group(parent_path) if parent_path else root
                value = item["value"]
                parent.attrs[name] = "" if value is None else value
                entry["sha256"] = _hash(p, kind, _scalar_bytes(item["type"], value),
                                        item["type"])
            else:
                parent = root.require_group(parent_path) if parent_path else root
                a = _contiguous(item["value"])
                if "owner" in item and orders[item["owner"]] is not None:
                    a = a[orders[item["owner"]]]  # fancy indexing: a new C-ordered array
                kw = {"compression": compression, "shuffle": True} \
                    if compression and a.size and a.ndim else {}
                parent.create_dataset(name, data=a, **kw)
                entry.update(dtype=a.dtype.str, shape=list(a.shape))
                entry["sha256"] = _hash(p, kind, _array_bytes(a), f"{a.dtype.str}{a.shape}")
            manifest.append(entry)
        text = json.dumps({"items": manifest}, separators=(",", ":"))
        f.create_dataset(_MANIFEST, data=text, dtype=h5py.string_dtype("utf-8"))
        f.attrs["format"] = CHECKPOINT_FORMAT
        f.attrs["format_version"] = CHECKPOINT_FORMAT_VERSION
        f.attrs["checksum_algorithm"] = "sha256"
        f.attrs["checksum"] = hashlib.sha256(text.encode()).hexdigest()
        f.attrs["created"] = datetime.now(UTC).isoformat(timespec="seconds")
    return target


# -- reading ------------------------------------------------------------------------------

def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint file does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot open as HDF5 (truncated or corrupted "
                              f"checkpoint?): {exc}") from exc
    try:
        fmt = f.attrs.get("format")
        version = f.attrs.get("format_version")
        if fmt != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{path}: not an {CHECKPOINT_FORMAT} file (format={fmt!r})")
        if version is None or int(version) != CHECKPOINT_FORMAT_VERSION:
            raise CheckpointError(f"{path}: checkpoint format version {version!r}, this reader "
                                  f"knows version {CHECKPOINT_FORMAT_VERSION}")
        if _STATE not in f:
            raise CheckpointError(f"{path}: checkpoint group '/{_STATE}' is missing")
    except CheckpointError:
        f.close()
        raise
    except Exception as exc:
        f.close()
        raise CheckpointError(f"{path}: unreadable checkpoint header: {exc}") from exc
    return f


def _manifest(f: h5py.File, path: Path) -> list[dict]:
    if _MANIFEST not in f:
        raise CheckpointError(f"{path}: checkpoint item '/{_MANIFEST}' (the table of "
                              "contents) is missing")
    try:
        text = f[_MANIFEST][()]
        text = text.decode("utf-8") if isinstance(text, bytes) else str(text)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot read '/{_MANIFEST}': {exc}") from exc
    if hashlib.sha256(text.encode()).hexdigest() != f.attrs.get("checksum"):
        raise CheckpointError(f"{path}: the manifest does not match its checksum (corrupted "
                              "checkpoint)")
    return json.loads(text)["items"]


def _restore_scalar(raw: Any, item: dict) -> Any:
    """The stored attribute as the type it was written with (JSON text stays text here)."""
    tag = item["type"]
    if tag == "none":
        return None
    if tag == "bool":
        return bool(raw)
    if tag == "int":
        return int(raw)
    if tag == "float":
        return float(raw)
    if tag in ("str", "json"):
        return raw.decode("utf-8") if isinstance(raw, bytes) else str(raw)
    return np.dtype(item["dtype"]).type(raw)


def _container(value: Any, container: str | None) -> Any:
    if container == "tuple":
        return _to_tuples(value)
    return value


def read_checkpoint(path: str | os.PathLike[str], *, order: str = "memory") -> dict:
    """Read a checkpoint written by :func:`write_checkpoint`; verify every item's sha256.

    ``order="memory"`` (default) returns the state exactly as it was written, per-particle
    arrays in their in-memory order; ``order="gid"`` returns them sorted by gid (for
    redistribution over a different number of MPI ranks). Raises :class:`CheckpointError`
    naming the file and the item for a missing, truncated or foreign file, a missing item,
    or bytes that do not match their checksum.
    """
    if order not in ("memory", "gid"):
        raise ValueError(f"order must be 'memory' or 'gid', got {order!r}")
    path = Path(path)
    with _open(path) as f:
        items = _manifest(f, path)
        root = f[_STATE]
        state: dict = {}
        groups: dict[str, dict] = {"": state}
        perms: dict[str, np.ndarray | None] = {}
        for item in items:
            p, kind = item["path"], item["kind"]
            parent_path, _, name = p.rpartition("/")
            try:
                if kind == "particles":
                    perms[p] = None
                    if not item["sorted"]:
                        ref = f"{p}/{_ORDER}" if p else _ORDER
                        if ref not in root:
                            raise CheckpointError(f"{path}: checkpoint item '{ref}' (the "
                                                  "particle order) is missing")
                        perm = root[ref][()]
                        if _hash(p, kind, _array_bytes(perm), "") != item["sha256"]:
                            raise CheckpointError(f"{path}: checkpoint item '{ref}' does not "
                                                  "match its checksum (corrupted checkpoint)")
                        perms[p] = perm
                    continue
                parent = groups.get(parent_path)
                if parent is None:
                    raise CheckpointError(f"{path}: the manifest lists '{p}' before its group")
                h5parent = root[parent_path] if parent_path else root
                if kind == "group":
                    if name not in h5parent:
                        raise CheckpointError(f"{path}: checkpoint item '{p}' (group) is "
                                              "missing")
                    parent[name] = groups[p] = {}
                elif kind == "scalar":
                    tag = item["type"]
                    if name not in h5parent.attrs:
                        raise CheckpointError(f"{path}: checkpoint item '{p}' (scalar "
                                              "attribute) is missing")
                    value = _restore_scalar(h5parent.attrs[name], item)
                    if _hash(p, kind, _scalar_bytes(tag, value), tag) != item["sha256"]:
                        raise CheckpointError(f"{path}: checkpoint item '{p}' does not match "
                                              "its checksum (corrupted checkpoint)")
                    if tag == "json":
                        value = _container(json.loads(value), item.get("container"))
                    parent[name] = value
                else:
                    if name not in h5parent:
                        raise CheckpointError(f"{path}: checkpoint item '{p}' (array "
                                              f"{tuple(item['shape'])} {item['dtype']}) is "
                                              "missing")
                    ds = h5parent[name]
                    a = np.asarray(ds[()] if ds.shape == () else ds[...])
                    if a.dtype.str != item["dtype"] or list(a.shape) != item["shape"] or \
                            _hash(p, kind, _array_bytes(a),
                                  f"{a.dtype.str}{a.shape}") != item["sha256"]:
                        raise CheckpointError(f"{path}: checkpoint item '{p}' does not match "
                                              "its checksum (corrupted checkpoint)")
                    perm = perms.get(item.get("owner")) if order == "memory" else None
                    if perm is not None:
                        restored = np.empty_like(a)
                        restored[perm] = a
                        a = restored
                    if "container" in item:
                        a = _container(a.tolist(), item["container"])
                    parent[name] = a
            except CheckpointError:
                raise
            except Exception as exc:  # h5py errors on damaged metadata
                raise CheckpointError(f"{path}: cannot read checkpoint item '{p}': "
                                      f"{type(exc).__name__}: {exc}") from exc
    return state


def checkpoint_info(path: str | os.PathLike[str]) -> dict:
    """Header of a checkpoint without reading its arrays: format, version, creation time and
    the top-level scalars (e.g. ``time``, ``step``). The manifest checksum is verified; the
    arrays are not (use :func:`read_checkpoint` for that)."""
    path = Path(path)
    with _open(path) as f:
        items = _manifest(f, path)
        info = {"format": CHECKPOINT_FORMAT, "format_version": int(f.attrs["format_version"]),
                "created": str(f.attrs.get("created", "")), "scalars": {}}
        attrs = f[_STATE].attrs
        for item in items:
            if item["kind"] == "scalar" and "/" not in item["path"] and item["path"] in attrs:
                value = _restore_scalar(attrs[item["path"]], item)
                if item["type"] == "json":
                    value = _container(json.loads(value), item.get("container"))
                info["scalars"][item["path"]] = value
    return info
