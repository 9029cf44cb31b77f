"""Parts to build heaps of: each a set of closed convex pieces a physics engine can collide, and, where
those only approximate it, the part's true surface.

:func:`load_parts` reads every mesh file of a directory (any type ``graspsearch grasp`` reads) as a part:
convex bodies are pieces as they are, the others are cut into convex pieces
(:func:`graspsearch.settle.physical_pieces`) and kept as the part's :attr:`Part.surface`.
:func:`load_shared_parts` reads the shared development set (``../shared/objects/blobNNN.obj``: irregular
unions of overlapping convex pieces, stored as separate closed bodies). The benchmark's own kinds are in
:mod:`graspsearch.bench.objectset`; :func:`graspsearch.heap.make_heap_of` settles any of these into a heap.

Frames and units: metres; each part in its own frame.
"""

from __future__ import annotations

import json
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

__all__ = ["KINDS", "Part", "load_parts", "load_shared_parts", "shared_manifest", "default_objects_dir"]

#: the kinds of part: builtin, shared ("blob") and any other mesh file (``"mesh"``, :func:`load_parts`)
KINDS: tuple[str, ...] = ("mug", "torus", "L", "T", "cross", "plate", "bowl", "rod", "multibody", "blob")
KINDS += ("mesh",)


@dataclass(frozen=True, eq=False)
class Part:
    """One part of the object set.

    Attributes
    ----------
    name : unique name, e.g. ``"mug-80"``, ``"plate-8mm"``, ``"blob505"``
    kind : one of :data:`KINDS`
    pieces : closed convex meshes, metres, in the part's own frame; they may overlap (a file's bodies as
        they are, convex or not, when loaded with ``load_parts(cut=False)``)
    surface : the part's true surface (same frame) when the pieces only approximate it: a body of its
        file that is not convex, cut into convex pieces for the physics engine
        (:func:`graspsearch.settle.physical_pieces`); None when the pieces are the part
    """

    name: str
    kind: str
    pieces: tuple[trimesh.Trimesh, ...]
    surface: trimesh.Trimesh | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"part name must be a non-empty string, got {self.name!r}")
        if self.kind not in KINDS:
            raise ValueError(f"part {self.name!r}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not isinstance(self.pieces, tuple) or not self.pieces:
            raise ValueError(f"part {self.name!r}: pieces must be a non-empty tuple of trimesh.Trimesh")
        for i, p in enumerate(self.pieces):
            if not isinstance(p, trimesh.Trimesh) or len(p.faces) == 0:
                raise ValueError(f"part {self.name!r}: piece {i} is not a non-empty trimesh.Trimesh")
            if not np.isfinite(p.vertices).all():
                raise ValueError(f"part {self.name!r}: piece {i} has non-finite vertices")
        sf = self.surface
        if sf is not None and not (isinstance(sf, trimesh.Trimesh) and len(sf.faces) > 0):
            raise ValueError(f"part {self.name!r}: surface must be None or a non-empty trimesh.Trimesh")

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The part's true mesh (a new object on each call), metres: its ``surface`` when it has one, else
        the pieces concatenated into one multi-body mesh."""
        if self.surface is not None:
            return self.surface.copy()
        return trimesh.util.concatenate([p.copy() for p in self.pieces])


# -- the shared set --------------------------------------------------------------------------------------


def default_objects_dir() -> Path | None:
    """``<repo>/../shared/objects`` when that directory exists, else None."""
    d = Path(__file__).resolve().parents[1].parent / "shared" / "objects"
    return d if d.is_dir() else None


def load_shared_parts(directory: str | Path) -> tuple[Part, ...]:
    """The ``blobNNN.obj`` files of ``directory`` as parts of kind ``"blob"``, sorted by name; each
    file's separate bodies (``trimesh`` split, ``only_watertight=False``) are its pieces. The files are
    in metres.

    Raises
    ------
    ValueError
        when ``directory`` is not a directory, holds no ``blob*.obj`` file, or a file holds no triangles.
    """
    d = Path(directory)
    if not d.is_dir():
        raise ValueError(f"object directory not found: {str(d)!r}")
    files = sorted(d.glob("blob*.obj"))
    if not files:
        raise ValueError(f"{d}: no blob*.obj files in the object directory")
    return tuple(sorted((_file_part(f, 1.0) for f in files), key=lambda p: p.name))


def load_parts(
    directory: str | Path,
    *,
    units: str = "m",
    cut: bool = True,
    cache_dir: str | Path | None = None,
    progress: Callable | None = None,
) -> tuple[Part, ...]:
    """Every mesh file in ``directory`` and its subdirectories (the types ``graspsearch grasp`` reads,
    :data:`graspsearch.meshfile.MESH_SUFFIXES`; names starting with a dot skipped) as a part, sorted by
    name: the object set of a benchmark run on meshes of your own (``--objects DIR``).

    Each file's separate bodies (``trimesh`` split, ``only_watertight=False``; corners the file stores
    more than once, as an STL or the texture seams of an OBJ do, are first joined) are the part's pieces
    where they are convex, as the shared ``blobNNN.obj`` files store them (so those load exactly as
    :func:`load_shared_parts` loads them); a body that is not convex is cut into convex pieces for the
    physics engine, and the part keeps its bodies as its true ``surface``
    (:func:`graspsearch.settle.physical_pieces`: about 2 s a body, and the ``coacd`` package). Names are
    the files' paths below ``directory`` without the suffix (the stem for a file at its top, ``"mug/model"``
    for ``mug/model.obj``); the kind is ``"blob"`` for ``blob*`` files, else ``"mesh"``. ``units``: the files'
    unit, one of :data:`graspsearch.meshfile.UNITS` (the parts are in metres), or ``"auto"``: each file's
    own, as ``graspsearch grasp`` reads it (the unit it declares, else metres for a part at most 1 unit
    across and millimetres above: for a directory of mixed units). With ``cut=False`` the
    bodies are the pieces as they are, convex or not: for what needs no physics engine (``bench parts``
    lays each part on its hull's most stable face), which then skips the decompositions; such parts are
    refused by :func:`graspsearch.settle.settle`. ``cache_dir`` keeps the decompositions for the next load
    (:func:`graspsearch.settle.convex_pieces`). ``progress`` wraps the iterator over the files (e.g.
    ``tqdm``: the first load of bodies to cut takes seconds each).

    Raises
    ------
    ValueError
        naming the directory or the file: not a directory, no mesh file in it, two files of one name, an
        unknown unit, a file that cannot be read or holds no triangles, a part outside 2 mm-1 m across
        (most likely the wrong unit), or a body that cannot be cut.
    """
    from graspsearch.meshfile import MESH_SUFFIXES, UNITS

    if units not in UNITS and units != "auto":
        raise ValueError(f"units must be one of {', '.join(UNITS)} or auto, got {units!r}")
    d = Path(directory)
    if not d.is_dir():
        raise ValueError(f"object directory not found: {str(d)!r}")
    files = sorted(
        f
        for f in d.rglob("*")
        if f.suffix.lower() in MESH_SUFFIXES
        and not any(x.startswith(".") for x in f.relative_to(d).parts)
        and f.is_file()
    )
    if not files:
        raise ValueError(
            f"{d}: no mesh files ({' '.join(MESH_SUFFIXES)}) in the object directory or its subdirectories"
        )
    names = [_part_name(f, d) for f in files]
    twice = sorted(s for s, n in Counter(names).items() if n > 1)
    if twice:
        raise ValueError(f"{d}: two files each for the parts {', '.join(twice)}: part names must be unique")
    scale = None if units == "auto" else UNITS[units]
    todo = list(zip(files, names, strict=True))
    parts = [_file_part(f, scale, cut, cache_dir, name) for f, name in (progress(todo) if progress else todo)]
    return tuple(sorted(parts, key=lambda p: p.name))


def _part_name(f: Path, top: Path) -> str:
    """A part's name: its file's path below ``top`` without the suffix, ``/``-separated (``"blob505"``,
    ``"mug/meshes/model"``)."""
    return f.relative_to(top).with_suffix("").as_posix()


def _file_part(
    f: Path,
    scale: float | None,
    cut: bool = True,
    cache_dir: str | Path | None = None,
    name: str | None = None,
) -> Part:
    """One mesh file as a :class:`Part` named ``name`` (default: the file's stem; see :func:`load_parts`),
    scaled by ``scale`` to metres (None: by the unit the file declares, else the one its size suggests,
    as ``graspsearch grasp --units auto`` reads it)."""
    from graspsearch.meshfile import UNITS, auto_units, load_geometry
    from graspsearch.settle import physical_pieces

    try:
        m = load_geometry(f)
    except Exception as e:  # a parser's own error, whatever its type: name the file, not a traceback
        raise ValueError(f"{f}: cannot be read as a mesh ({type(e).__name__}: {e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise ValueError(f"{f}: no triangles in the file")
    if len(np.unique(m.vertices, axis=0)) < len(m.vertices):
        # corners stored more than once (an STL's triangle soup, an OBJ's texture seams): joined again, else
        # a body falls apart into open sheets; the shared blobNNN.obj files store each corner once
        m.merge_vertices(merge_tex=True, merge_norm=True)
    read_as = ""
    if scale is None:
        unit, why = auto_units(m, f, float(np.max(m.extents)))
        scale, read_as = UNITS[unit], f" (read in {unit}: {why})"
    if scale != 1.0:
        m.apply_scale(scale)
    size = float(np.max(m.extents))
    if not 0.002 <= size <= 1.0:  # a part for a two-finger hand, in metres: a wrong --units, most likely
        raise ValueError(
            f"{f}: {size:.4g} m across{read_as}, outside the 0.002-1 m a part for a two-finger hand spans: "
            "give the files' unit (--units m|cm|mm|in|auto)"
        )
    kind = "blob" if f.stem.startswith("blob") else "mesh"
    try:
        bodies = tuple(m.split(only_watertight=False))
        with warnings.catch_warnings(record=True) as said:  # said again below, naming the file
            warnings.simplefilter("always")
            pieces, surface = physical_pieces(bodies, cache_dir=cache_dir) if cut else (bodies, None)
    except ValueError as e:
        raise ValueError(f"{f}: {e}") from None
    for w in said:
        warnings.warn(f"{f}: {w.message}", w.category, stacklevel=3)
    return Part(name or f.stem, kind, pieces, surface)


def shared_manifest(directory: str | Path) -> dict[str, dict]:
    """``manifest.json`` of the shared set as {part name: entry} (entry keys as in the file)."""
    with open(Path(directory) / "manifest.json") as fh:
        return {Path(e["file"]).stem: e for e in json.load(fh)}
