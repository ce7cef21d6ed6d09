"""Particle snapshots: one HDF5 file per output time, indexed by one XDMF file for ParaView.

Layout (``out_dir`` is the run's output directory, ``basename`` defaults to ``particles``)::

    out_dir/particles.xdmf                   # index: Temporal Collection of Uniform grids
    out_dir/particles/particles_00000000.h5  # one file per snapshot, named by time step
    out_dir/particles/particles_00000150.h5
    ...

Each snapshot file holds the particles of the selected kinds **sorted by gid** (Direct
neighbour search reorders the arrays every step; sorted files make the time series of one
particle comparable), with positions padded to three components (z = 0 in 2D)::

    /position        (n, 3) float32 (float64 with float32=False)
    /velocity        (n, 3) float32 | float64
    /pressure        (n,)   float32 | float64
    /number_density  (n,)   float32 | float64
    /kind            (n,)   int32 (mps_core.particles FLUID=0 WALL=1 DUMMY=2 RIGID=3 BUFFER=4)
    /gid             (n,)   int64
    /body            (n,)   int32 (only when "body" is in fields)
    /<extra>         (n,) or (n, 3): any array of Particles.extra named in fields
    /connectivity    (n,)   int32 (int64 beyond 2**31 particles): 0 .. n-1, the vertex cells
    attributes: format, format_version, time, step, dim, n_particles, n_particles_run, kinds,
                sorted_by = "gid", float_precision (4 or 8)

Integers narrower than 32 bits (``kind`` is int8 in memory, boolean extras) are widened to
int32 on disk: XDMF's 1-byte types are read differently by different readers (older Xdmf3
builds read a 1-byte dataset declared ``Int`` into 4-byte slots; ``Char`` becomes a VTK char
array; meshio knows only ``Int``/1), while ``Int``/4 means the same to all of them.

Each grid lists ``position`` a second time, as a Vector attribute on the nodes (the same
dataset): meshio's ``TimeSeriesReader`` reads the geometry of the first grid only, and the
attributes of every step, so a meshio user follows the particles through
``point_data["position"]``; ParaView and VTK's ``vtkXdmfReader`` move the points by the
geometry of each step.

The explicit ``/connectivity`` (gzip, shuffled: a few hundred bytes per million particles)
is there because ParaView's Xdmf3 reader makes one vertex cell per connectivity entry and
no cell at all for a Polyvertex topology without data; points without cells do not render.

Crash safety: every snapshot file is written to a temporary name in the same directory and
renamed onto its final name when complete (:func:`tsunami_io.atomic.atomic_output`); the XDMF
index is then rewritten whole, again through a temporary file and a rename. A run killed at
any moment therefore leaves an index that references only complete snapshot files: the
previous snapshots stay readable, and at worst a hidden ``.particles_*.h5.tmp-*`` file is
left behind (a new :class:`SnapshotWriter` on the directory removes it). There is no
long-lived open HDF5 file whose metadata a kill could corrupt.

Restart: ``SnapshotWriter(..., append=True)`` reads the existing index; a snapshot written
at step s drops the index entries (and files) of steps >= s that a killed run left after its
last checkpoint, so the index stays ordered and free of duplicates.
"""

from __future__ import annotations

import contextlib
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from mps_core.particles import KIND_NAMES, Particles
from tsunami_io.atomic import atomic_output

__all__ = ["SNAPSHOT_FORMAT", "SNAPSHOT_FORMAT_VERSION", "DEFAULT_FIELDS", "SnapshotError",
           "SnapshotWriter", "SnapshotEntry", "gid_order", "read_snapshot", "read_index",
           "validate_xdmf", "xdmf_number_type"]

SNAPSHOT_FORMAT = "mps_core.snapshot"
SNAPSHOT_FORMAT_VERSION = 1

#: fields written by default, besides the positions
DEFAULT_FIELDS = ("velocity", "pressure", "number_density", "kind", "gid")

# snapshot field name -> Particles attribute; vectors are padded to 3 components
_STANDARD = {"velocity": "v", "pressure": "p", "number_density": "n", "kind": "kind",
             "gid": "gid", "body": "body"}
_RESERVED = {"position", "connectivity"}

#: numpy dtype -> (XDMF NumberType, Precision); the writer never emits the 1- and 2-byte
#: integer types (it widens them to int32), the validator accepts them.
_XDMF_TYPES = {
    np.dtype(np.float32): ("Float", "4"), np.dtype(np.float64): ("Float", "8"),
    np.dtype(np.int8): ("Int", "1"), np.dtype(np.int16): ("Int", "2"),
    np.dtype(np.int32): ("Int", "4"), np.dtype(np.int64): ("Int", "8"),
    np.dtype(np.uint8): ("UInt", "1"), np.dtype(np.uint16): ("UInt", "2"),
    np.dtype(np.uint32): ("UInt", "4"), np.dtype(np.uint64): ("UInt", "8"),
}
# what a reader may find declared, for validation (Char/UChar are the XDMF 1-byte names)
_XDMF_TO_NUMPY = {v: k for k, v in _XDMF_TYPES.items()}
_XDMF_TO_NUMPY[("Char", "1")] = np.dtype(np.int8)
_XDMF_TO_NUMPY[("UChar", "1")] = np.dtype(np.uint8)


class SnapshotError(ValueError):
    """A snapshot file or XDMF index that is missing, malformed or inconsistent."""


def xdmf_number_type(dtype) -> tuple[str, str]:
    """(NumberType, Precision) that XDMF uses for ``dtype``."""
    try:
        return _XDMF_TYPES[np.dtype(dtype)]
    except KeyError:
        raise TypeError(f"no XDMF number type for dtype {np.dtype(dtype)}") from None


def gid_order(gid: np.ndarray) -> np.ndarray | None:
    """Permutation that sorts ``gid`` ascending, or None when it is already sorted.

    Global ids are unique, so the unstable (faster) argsort is deterministic.
    """
    gid = np.asarray(gid)
    if gid.size < 2 or bool(np.all(gid[1:] > gid[:-1])):
        return None
    return np.argsort(gid)


@dataclass
class SnapshotEntry:
    """One time level of the index: the grid element and what it points at."""

    step: int
    time: float
    file: str  # relative to the XDMF file's directory, POSIX separators
    grid: ET.Element


def _pad3(a: np.ndarray) -> np.ndarray:
    if a.ndim == 2 and a.shape[1] < 3:
        out = np.zeros((a.shape[0], 3), dtype=a.dtype)
        out[:, : a.shape[1]] = a
        return out
    return a


def _data_item(ref: str, shape: tuple[int, ...], dtype) -> ET.Element:
    number_type, precision = xdmf_number_type(dtype)
    item = ET.Element("DataItem", {"Dimensions": " ".join(str(s) for s in shape),
                                   "NumberType": number_type, "Precision": precision,
                                   "Format": "HDF"})
    item.text = ref
    return item


def _fmt_time(t: float) -> str:
    return repr(float(t))  # shortest string that round-trips the float64


class SnapshotWriter:
    """Write particle snapshots (HDF5, one file per output) and keep ``<basename>.xdmf`` valid.

    Parameters
    ----------
    out_dir : the directory of the index; snapshot files go to ``out_dir/<basename>/``.
    basename : name of the index (``<basename>.xdmf``) and prefix of the snapshot files.
    fields : attributes to write besides the positions: any of ``velocity``, ``pressure``,
        ``number_density``, ``kind``, ``gid``, ``body``, or a key of ``Particles.extra``
        (an (n,) array becomes a Scalar, an (n, d) array a Vector padded to 3 components).
        ``gid`` is always stored, listed or not, since it keys the sort.
    float32 : store floating-point arrays as float32 (positions keep about 7 significant
        digits: 0.06 mm at 1 km from the origin); ``False`` stores float64.
    kinds : particle kinds to write (e.g. ``(FLUID, WALL, RIGID)`` to skip dummies); None
        writes all.
    compression : ``None`` (default, fastest), ``"gzip"`` or ``"lzf"`` for the data arrays.
    append : continue an existing index (restart) instead of starting a new one. Without it,
        snapshot files of an earlier run in ``out_dir/<basename>/`` are removed.
    """

    def __init__(self, out_dir: str | os.PathLike[str], basename: str = "particles",
                 fields: Sequence[str] = DEFAULT_FIELDS, float32: bool = True,
                 kinds: Iterable[int] | None = None, compression: str | None = None,
                 append: bool = False):
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", basename):
            raise ValueError(f"basename must be a plain file name, got {basename!r}")
        self.out_dir = Path(out_dir)
        self.basename = basename
        self.index_path = self.out_dir / f"{basename}.xdmf"
        self.snap_dir = self.out_dir / basename
        fields = tuple(fields)
        for name in fields:
            if name in _RESERVED:
                raise ValueError(f"field name {name!r} is reserved (always written)")
        if len(set(fields)) != len(fields):
            raise ValueError(f"fields listed twice: {fields}")
        self.fields = fields if "gid" in fields else (*fields, "gid")
        self.float_dtype = np.dtype(np.float32 if float32 else np.float64)
        self.kinds = None if kinds is None else np.array(sorted(set(int(k) for k in kinds)),
                                                         dtype=np.int8)
        if self.kinds is not None:
            unknown = [int(k) for k in self.kinds if int(k) not in KIND_NAMES]
            if unknown:
                raise ValueError(f"unknown particle kinds {unknown}; known: {KIND_NAMES}")
        if compression not in (None, "gzip", "lzf"):
            raise ValueError(f"compression must be None, 'gzip' or 'lzf', got {compression!r}")
        self.compression = compression
        self.snap_dir.mkdir(parents=True, exist_ok=True)
        self._pattern = re.compile(rf"{re.escape(basename)}_(\d+)\.h5")
        self._remove_temporaries()
        self.entries: list[SnapshotEntry] = []
        if append and self.index_path.exists():
            self.entries = read_index(self.index_path)
        if not append:
            # an empty index first, so that no index ever points at a file removed here
            self._publish_index()
            for f in self.snap_dir.iterdir():
                if self._pattern.fullmatch(f.name):
                    f.unlink()
        self.closed = False

    # -- paths ---------------------------------------------------------------------------
    def snapshot_path(self, step: int) -> Path:
        """Path of the snapshot file of time step ``step``."""
        return self.snap_dir / f"{self.basename}_{int(step):08d}.h5"

    def _remove_temporaries(self) -> None:
        stale = re.compile(rf"\.{re.escape(self.basename)}(_\d+\.h5|\.xdmf)\.tmp-.*")
        for d in (self.snap_dir, self.out_dir):
            for f in d.iterdir():
                if stale.fullmatch(f.name):
                    with contextlib.suppress(OSError):
                        f.unlink()

    # -- writing -------------------------------------------------------------------------
    def _arrays(self, particles: Particles) -> tuple[dict[str, np.ndarray], dict]:
        """Selected, gid-sorted, converted arrays of one snapshot (nothing written yet)."""
        sel = None
        if self.kinds is not None:
            sel = np.flatnonzero(np.isin(particles.kind, self.kinds))
        gid = particles.gid if sel is None else particles.gid[sel]
        order = gid_order(gid)
        if sel is None:
            take = order
        else:
            take = sel if order is None else sel[order]

        def pick(a: np.ndarray) -> np.ndarray:
            return a if take is None else a[take]

        n = particles.size if take is None else take.size
        fdt = self.float_dtype
        out = {"position": _pad3(pick(particles.x).astype(fdt, copy=False))}
        for name in self.fields:
            if name in _STANDARD:
                a = getattr(particles, _STANDARD[name])
            elif name in particles.extra:
                a = np.asarray(particles.extra[name])
            else:
                raise KeyError(f"snapshot field {name!r} is neither one of {sorted(_STANDARD)} "
                               f"nor a key of particles.extra {sorted(particles.extra)}")
            if a.shape[0] != particles.size or a.ndim > 2:
                raise ValueError(f"snapshot field {name!r} has shape {a.shape}, expected "
                                 f"({particles.size},) or ({particles.size}, d)")
            a = pick(a)
            if np.issubdtype(a.dtype, np.floating):
                a = a.astype(fdt, copy=False)
            elif a.dtype == np.bool_ or (a.dtype.kind in "iu" and a.dtype.itemsize < 4):
                a = a.astype(np.int32)  # see the module docstring
            elif a.dtype == np.uint64:  # Xdmf3 reads every UInt as 32-bit
                if a.size and a.max() >= 2**63:
                    raise ValueError(f"snapshot field {name!r}: uint64 values beyond int64")
                a = a.astype(np.int64)
            out[name] = _pad3(a)
        out["connectivity"] = np.arange(n, dtype=np.int32 if n < 2**31 else np.int64)
        kinds = self.kinds if self.kinds is not None else np.array(sorted(KIND_NAMES), np.int8)
        attrs = {"format": SNAPSHOT_FORMAT, "format_version": SNAPSHOT_FORMAT_VERSION,
                 "dim": particles.dim, "n_particles": n, "n_particles_run": particles.size,
                 "kinds": kinds, "sorted_by": "gid",
                 "float_precision": self.float_dtype.itemsize}
        return out, attrs

    def _filters(self, name: str, a: np.ndarray) -> dict:
        if not a.size:
            return {}  # HDF5 filters need a chunked layout, which an empty dataset cannot have
        if name == "connectivity":
            return {"compression": "gzip", "compression_opts": 1, "shuffle": True}
        if self.compression is not None:
            return {"compression": self.compression, "shuffle": True}
        return {}

    def _grid(self, step: int, time: float, rel: str, arrays: dict[str, np.ndarray]) -> ET.Element:
        n = arrays["position"].shape[0]
        grid = ET.Element("Grid", {"Name": f"step_{int(step):08d}", "GridType": "Uniform"})
        ET.SubElement(grid, "Time", {"Value": _fmt_time(time)})
        ET.SubElement(grid, "Information", {"Name": "step", "Value": str(int(step))})
        conn = arrays["connectivity"]
        topo = ET.SubElement(grid, "Topology", {"TopologyType": "Polyvertex",
                                                "NumberOfElements": str(n),
                                                "NodesPerElement": "1"})
        topo.append(_data_item(f"{rel}:/connectivity", conn.shape, conn.dtype))
        geom = ET.SubElement(grid, "Geometry", {"GeometryType": "XYZ"})
        pos = arrays["position"]
        geom.append(_data_item(f"{rel}:/position", pos.shape, pos.dtype))
        # the positions once more as a point attribute: meshio's time-series reader takes
        # the geometry of the first grid only and reads the attributes of every step
        attr = ET.SubElement(grid, "Attribute", {"Name": "position", "AttributeType": "Vector",
                                                 "Center": "Node"})
        attr.append(_data_item(f"{rel}:/position", pos.shape, pos.dtype))
        for name, a in arrays.items():
            if name in _RESERVED:
                continue
            attr = ET.SubElement(grid, "Attribute", {
                "Name": name, "AttributeType": "Vector" if a.ndim == 2 else "Scalar",
                "Center": "Node"})
            attr.append(_data_item(f"{rel}:/{name}", a.shape, a.dtype))
        return grid

    def write(self, particles: Particles, time: float, step: int) -> Path:
        """Write one snapshot and republish the index; returns the snapshot file's path.

        A snapshot at a step that the index already holds (or precedes) replaces the entries
        of that step and later ones: the continuation of a restarted run.
        """
        if self.closed:
            raise RuntimeError("SnapshotWriter is closed")
        step = int(step)
        time = float(time)
        if not np.isfinite(time):
            raise ValueError(f"snapshot time must be finite, got {time}")
        keep = [e for e in self.entries if e.step < step]
        dropped = [e for e in self.entries if e.step >= step]
        if keep and not time > keep[-1].time:
            raise ValueError(f"snapshot at step {step} has time {time!r}, not after the "
                             f"previous snapshot (step {keep[-1].step}, time {keep[-1].time!r})")
        arrays, attrs = self._arrays(particles)
        attrs.update(time=time, step=step)
        path = self.snapshot_path(step)
        with atomic_output(path) as tmp:
            with h5py.File(tmp, "w") as f:
                for key, value in attrs.items():
                    f.attrs[key] = value
                for name, a in arrays.items():
                    f.create_dataset(name, data=a, **self._filters(name, a))
        rel = path.relative_to(self.out_dir).as_posix()
        self.entries = [*keep, SnapshotEntry(step, time, rel, self._grid(step, time, rel, arrays))]
        self._publish_index()
        for e in dropped:
            stale = self.out_dir / e.file
            if stale != path:
                with contextlib.suppress(FileNotFoundError):
                    stale.unlink()
        return path

    def _publish_index(self) -> None:
        root = ET.Element("Xdmf", {"Version": "3.0"})
        domain = ET.SubElement(root, "Domain")
        series = ET.SubElement(domain, "Grid", {"Name": self.basename, "GridType": "Collection",
                                                "CollectionType": "Temporal"})
        for e in self.entries:
            series.append(e.grid)
        ET.indent(root, space="  ")
        text = ('<?xml version="1.0" encoding="utf-8"?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n'
                + ET.tostring(root, encoding="unicode") + "\n")
        with atomic_output(self.index_path) as tmp:
            tmp.write_text(text, encoding="utf-8")

    def close(self) -> None:
        """Finish: the index is already complete after every write; this only republishes it
        (an empty run gets an empty, valid index) and refuses further writes."""
        if not self.closed:
            self._publish_index()
            self.closed = True

    def __enter__(self) -> SnapshotWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading and validation ---------------------------------------------------------------

def read_snapshot(path: str | os.PathLike[str]) -> dict:
    """Arrays of one snapshot file (``position``, ``gid``, ...) and ``"attrs"`` (a dict)."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise SnapshotError(f"{path}: cannot open snapshot file: {exc}") from exc
    with f:
        if f.attrs.get("format") != SNAPSHOT_FORMAT:
            raise SnapshotError(f"{path}: not an {SNAPSHOT_FORMAT} file")
        out = {name: f[name][()] for name in f}
        attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
    out["attrs"] = attrs
    return out


def _series(index: Path) -> ET.Element:
    try:
        root = ET.parse(index).getroot()
    except (OSError, ET.ParseError) as exc:
        raise SnapshotError(f"{index}: cannot read XDMF index: {exc}") from exc
    domain = root.find("Domain")
    series = None if domain is None else domain.find("Grid")
    if (root.tag != "Xdmf" or series is None or series.get("GridType") != "Collection"
            or series.get("CollectionType") != "Temporal"):
        raise SnapshotError(f"{index}: no Temporal Collection grid under Xdmf/Domain")
    return series


def read_index(index: str | os.PathLike[str]) -> list[SnapshotEntry]:
    """The entries of an index written by :class:`SnapshotWriter`, in file order."""
    index = Path(index)
    entries = []
    for grid in _series(index).findall("Grid"):
        name = grid.get("Name")
        t = grid.find("Time")
        info = grid.find("Information[@Name='step']")
        geom = grid.find("Geometry/DataItem")
        if t is None or info is None or geom is None or not geom.text:
            raise SnapshotError(f"{index}: grid {name!r} lacks Time, step or Geometry")
        entries.append(SnapshotEntry(step=int(info.get("Value")), time=float(t.get("Value")),
                                     file=geom.text.strip().rsplit(":", 1)[0], grid=grid))
    return entries


def validate_xdmf(index: str | os.PathLike[str]) -> list[dict]:
    """Check an index against the HDF5 files it references; return one summary per grid.

    For every grid: a Time, times strictly increasing; Polyvertex topology with
    NumberOfElements = n; XYZ geometry of shape (n, 3); every DataItem points at an existing
    file and dataset whose shape equals Dimensions and whose dtype matches
    NumberType/Precision; Scalar attributes (n,), Vector attributes (n, 3). Raises
    :class:`SnapshotError` naming the grid and the item at the first violation.
    """
    index = Path(index)
    base = index.parent
    out = []
    previous = -np.inf
    for grid in _series(index).findall("Grid"):
        name = grid.get("Name")
        where = f"{index}: grid {name!r}"
        if grid.get("GridType") != "Uniform":
            raise SnapshotError(f"{where}: GridType is {grid.get('GridType')!r}, not Uniform")
        t = grid.find("Time")
        if t is None:
            raise SnapshotError(f"{where}: no Time element")
        time = float(t.get("Value"))
        if not time > previous:
            raise SnapshotError(f"{where}: time {time} does not increase (previous {previous})")
        previous = time
        topo = grid.find("Topology")
        if topo is None or topo.get("TopologyType") != "Polyvertex":
            raise SnapshotError(f"{where}: Topology is not Polyvertex")
        n = int(topo.get("NumberOfElements"))
        geom = grid.find("Geometry")
        if geom is None or geom.get("GeometryType") != "XYZ":
            raise SnapshotError(f"{where}: Geometry is not XYZ")
        items = [("Topology", topo, (n,)), ("Geometry", geom, (n, 3))]
        for attr in grid.findall("Attribute"):
            kind = attr.get("AttributeType")
            if kind not in ("Scalar", "Vector") or attr.get("Center") != "Node":
                raise SnapshotError(f"{where}: attribute {attr.get('Name')!r} is {kind!r} "
                                    f"centred on {attr.get('Center')!r}")
            items.append((f"attribute {attr.get('Name')!r}", attr,
                          (n,) if kind == "Scalar" else (n, 3)))
        fields = {}
        for label, elem, expected in items:
            data = elem.findall("DataItem")
            if len(data) != 1:
                raise SnapshotError(f"{where}: {label} needs exactly one DataItem")
            item = data[0]
            dims = tuple(int(s) for s in item.get("Dimensions", "").split())
            if dims != expected:
                raise SnapshotError(f"{where}: {label} declares Dimensions {dims}, "
                                    f"expected {expected}")
            if item.get("Format") != "HDF":
                raise SnapshotError(f"{where}: {label} is not Format=HDF")
            key = (item.get("NumberType", "Float"), item.get("Precision", "4"))
            if key not in _XDMF_TO_NUMPY:
                raise SnapshotError(f"{where}: {label} has unknown number type {key}")
            file, _, h5path = (item.text or "").strip().rpartition(":")
            target = base / file
            try:
                with h5py.File(target, "r") as f:
                    if h5path not in f:
                        raise SnapshotError(f"{where}: {label}: dataset {h5path} missing in "
                                            f"{target}")
                    ds = f[h5path]
                    shape, dtype = ds.shape, ds.dtype
            except OSError as exc:
                raise SnapshotError(f"{where}: {label}: cannot open {target}: {exc}") from exc
            if shape != dims:
                raise SnapshotError(f"{where}: {label}: {target}:{h5path} has shape {shape}, "
                                    f"the index declares {dims}")
            if dtype != _XDMF_TO_NUMPY[key]:
                raise SnapshotError(f"{where}: {label}: {target}:{h5path} is {dtype}, the "
                                    f"index declares {key[0]} precision {key[1]}")
            fields[label] = (shape, str(dtype))
        out.append({"grid": name, "time": time, "n": n, "items": fields})
    return out
