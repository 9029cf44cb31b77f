"""Stand-ins for the object set's parts in tests: a name, a kind and convex box pieces."""

from __future__ import annotations

import trimesh


def piece(extents, centre) -> trimesh.Trimesh:
    """A box of ``extents`` (metres) centred at ``centre``: one convex closed piece."""
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(centre)
    return m


class Part:
    """A stand-in part: ``name``, ``kind`` and ``pieces`` (a tuple of convex closed meshes)."""

    def __init__(self, name, kind, pieces):
        self.name, self.kind, self.pieces = name, kind, tuple(pieces)
