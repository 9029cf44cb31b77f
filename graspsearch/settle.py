"""Objects made of convex pieces dropped onto the base plane and settled by a physics engine (MuJoCo).

:func:`settle` builds an MJCF model in memory: the base plane ``z = base_z``, and one free body per
object with one mesh geom per convex piece (MuJoCo collides the convex hull of a mesh geom, which is the
piece itself, so contacts are exact for convex pieces; the pieces of one body never collide with each
other). The objects are dropped one at a time, each in a random orientation over a small disc with its
lowest point just above the heap's highest, once everything dropped before is at rest (so they stack
into a heap instead of bouncing apart); the simulation steps until every body is at rest (linear and
angular speeds below the thresholds for a while) or the time limit. Each body's pose is read back and
applied to its pieces.

:func:`penetration_depths` measures, independently of the engine, how deep the settled objects overlap:
the surface of every object (its vertices and points sampled on its faces) against the half-space
representation of every piece of every other object. :class:`SettleResult` reports the largest depth,
whether everything came to rest and the lowest point above the plane.

Everything is deterministic for a given ``rng`` (MuJoCo itself is deterministic).

Frames and units: world frame, z up, metres, seconds; poses are (4, 4) ``world_M_object``.
"""

from __future__ import annotations

import collections
import hashlib
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from ._cut import load_points, save_points

__all__ = [
    "SettleParams",
    "SettleResult",
    "settle",
    "penetration_depths",
    "random_rotation",
    "net_motion_at_rest",
    "convex_pieces",
    "physical_pieces",
    "default_cache_dir",
]


@dataclass(frozen=True)
class SettleParams:
    """Parameters of the drop and the simulation (metres, seconds, kg / m^3)."""

    drop_radius: float = 0.04  #: objects start above a disc of this radius around ``center``
    drop_gap: float = 0.005  #: an object is released this far above the heap's highest point
    timestep: float = 0.002  #: simulation step
    #: simulated seconds after which a heap at rest on average (:func:`net_motion_at_rest`: bodies the
    #: contacts keep vibrating in place) is taken as it is
    max_time: float = 8.0
    #: simulated time limit of a heap still moving at ``max_time``: it runs on until it is at rest (the
    #: last of 8 public CAD and scan models dropped onto a heap rocked at 17-33 mm/s at 8 s and lay still
    #: by 9.5 s); a heap still moving then is returned as it is, ``at_rest`` False
    max_time_moving: float = 20.0
    max_time_each: float = 1.0  #: the next object is dropped after this long even if the heap still moves
    min_time: float = 0.3  #: never stop sooner than this after the last drop
    rest_linear: float = 0.005  #: m/s: a body is at rest below this speed ...
    rest_angular: float = 0.05  #: rad/s: ... and this angular speed
    rest_time: float = 0.2  #: ... for this long, every body at once
    density: float = 700.0  #: kg / m^3 of every piece
    friction: float = 0.8  #: sliding friction of every contact
    #: N m s / rad (and N s / m) damping of every body's free joint: stops a 4 cm cylinder rolling on its
    #: side within about a second (rotational time constant about 0.3 s), negligible for the fall (linear
    #: time constant several minutes); it adds no static force, so rest poses are those of free bodies
    damping: float = 1e-4
    margin_check: int = 2000  #: surface points sampled per object for the penetration check
    base_z: float = 0.0  #: height of the base plane
    center: tuple[float, float] = (0.0, 0.0)  #: (x, y) of the drop disc's centre

    def __post_init__(self) -> None:
        for name in ("drop_radius", "timestep", "max_time", "max_time_each", "rest_linear", "rest_angular"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"settle.{name} must be a finite number > 0, got {v!r}")
        if not (0 <= self.min_time <= self.max_time):
            raise ValueError(f"settle.min_time must be in [0, max_time], got {self.min_time}")
        t = self.max_time_moving
        if isinstance(t, bool) or not (isinstance(t, int | float) and math.isfinite(t)) or t < self.max_time:
            raise ValueError(f"settle.max_time_moving must be a finite number >= max_time, got {t!r}")
        if not (self.density > 0 and self.damping >= 0):
            raise ValueError(f"settle.density must be > 0, damping >= 0: {self.density}, {self.damping}")
        if not (self.friction > 0 and self.drop_gap >= 0 and self.rest_time >= 0):
            raise ValueError("settle.friction must be > 0, drop_gap and rest_time >= 0")
        if self.margin_check < 10:
            raise ValueError(f"settle.margin_check must be >= 10, got {self.margin_check}")


@dataclass(frozen=True, eq=False)
class SettleResult:
    """What :func:`settle` returns.

    Attributes
    ----------
    poses : (k, 4, 4) float64, ``world_M_object`` of each object: its settled pieces are its input pieces,
        shifted so that their mean vertex is the origin, transformed by it
    pieces : per object, its settled convex pieces (world frame, metres)
    meshes : per object, its pieces concatenated into one multi-body mesh (world frame)
    at_rest : every object released, and either every body slower than the rest thresholds at the end, or
        every body within those speeds times ``rest_time`` of where it was ``rest_time`` before the end,
        at every step in between (:func:`net_motion_at_rest`: a body the engine's contacts keep vibrating
        in place, at 2-3 mm/s but 0.01 mm net over seconds, is at rest; one that rocks or creeps is not)
    sim_time : simulated seconds
    max_speed : (k,) float64, m/s, each body's final linear speed
    max_penetration : metres, the largest overlap of two objects (:func:`penetration_depths`)
    min_height : metres, the lowest point of any object above the base plane (negative: below it)
    max_spin : (k,) float64, rad/s, each body's final angular speed (a bowl rocking on its rim is slow
        along its path and fast in spin)
    """

    poses: np.ndarray
    pieces: tuple[tuple[trimesh.Trimesh, ...], ...]
    meshes: tuple[trimesh.Trimesh, ...]
    at_rest: bool
    sim_time: float
    max_speed: np.ndarray
    max_penetration: float
    min_height: float
    max_spin: np.ndarray = field(default_factory=lambda: np.zeros(0))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) float64 rotation drawn uniformly (a normalised Gaussian quaternion)."""
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def convex_pieces(
    body: trimesh.Trimesh,
    *,
    threshold: float = 0.02,
    seed: int = 0,
    max_faces: int = 8000,
    cache_dir: str | Path | None = None,
    timeout: float = 60.0,
    max_pieces: int = 64,
) -> tuple[trimesh.Trimesh, ...]:
    """Convex closed pieces whose union approximates ``body``, for the engine to collide: ``(body,)``
    when it is convex already, else an approximate convex decomposition (CoACD, the ``coacd`` package:
    a benchmark dependency, imported here only). ``threshold`` is CoACD's concavity bound, relative to
    the body's size: at 0.02 the pieces reach at most 0.75 mm outside a bowl 100 mm wide and 0.53 mm
    outside a torus 76 mm wide (2.2 and 1.0 mm at 0.05, 1.0 and 0.9 mm at 0.03), so a part resting on
    them floats that little above its true surface; 43 and 21 pieces in 2.3 and 3.2 s. A body of more
    than ``max_faces`` triangles is decimated to that many first (quadric error, Open3D): the pieces are
    what the engine collides, not the part's surface (a torus of 90 000 triangles: 36 pieces in 12.6 s,
    at most 0.60 mm outside it, against 64 in 28 s and the same 0.60 mm from 20 000; from 4 000, 4 mm).
    Deterministic for a given ``seed``. With ``cache_dir`` the decomposition is kept there, one file per
    body, parameters and CoACD release, and read back the next time (:func:`default_cache_dir`); a cache
    that cannot be written is skipped. At most ``max_pieces`` pieces (CoACD merges the closest beyond
    that; -1: no limit): a public CAD part of 7 436 triangles gave 490, a 20 mm cube engraved with
    letters 189, and a heap of such parts held MuJoCo for minutes; the meshes of our own stay below 64
    (a mug 59, a bowl 43, pieces identical). CoACD runs in a process of its own (:mod:`graspsearch._cut`),
    stopped after ``timeout`` seconds: the body is then its convex hull, with a warning (kept in the
    cache under that timeout), where CoACD had taken more than 5 minutes on a CAD part of 3 878 triangles.

    A convex body wound inside out gives its hull (the same solid, wound outwards). An open body (a scan
    with holes) is closed by filling its holes first; one that stays open bounds no solid to cut, and
    gives its convex hull, which is what the engine would collide anyway (a decomposition of the open
    sheet took 72 s for a hemisphere of 750 triangles, into 161 slivers).

    Raises ValueError when ``body`` is no mesh with triangles, when ``coacd`` is not installed, or when
    the decomposition gives no piece with volume."""
    if not isinstance(body, trimesh.Trimesh) or len(body.faces) == 0:
        raise ValueError("convex_pieces: body must be a trimesh.Trimesh with triangles")
    if not (isinstance(timeout, int | float) and timeout > 0) or not (max_pieces == -1 or max_pieces >= 1):
        raise ValueError(
            f"convex_pieces: need timeout > 0 and max_pieces -1 or >= 1, got {timeout!r}, {max_pieces!r}"
        )
    if body.is_convex:
        return (body,) if body.volume > 0 else (trimesh.convex.convex_hull(np.asarray(body.vertices)),)
    if not body.is_watertight:
        closed = body.copy()
        closed.fill_holes()
        if not closed.is_watertight:
            return (trimesh.convex.convex_hull(np.asarray(body.vertices)),)
        body = closed
        if body.is_convex and body.volume > 0:
            return (body,)
    from importlib.util import find_spec

    if find_spec("coacd") is None:  # the decomposition runs in a process of its own (graspsearch._cut)
        raise ValueError(
            "a non-convex body needs an approximate convex decomposition for the physics engine, and the "
            "coacd package is not installed: pip install 'graspsearch[bench]'"
        )
    v, f = np.asarray(body.vertices, dtype=np.float64), np.asarray(body.faces, dtype=np.int64)
    cached = None
    if cache_dir is not None:
        from importlib.metadata import version

        key = hashlib.sha256(np.ascontiguousarray(v).tobytes() + np.ascontiguousarray(f).tobytes())
        key.update(f"pieces 1|{threshold!r}|{int(seed)}|{int(max_faces)}|{version('coacd')}".encode())
        key.update(f"|at most {int(max_pieces)}".encode())
        cached = Path(cache_dir) / f"{key.hexdigest()}.npz"
        hull_kept = cached.with_name(f"{cached.stem}-hull-{timeout:g}s.npz")  # stopped under this timeout
        for kept in (cached, hull_kept):
            if kept.is_file():
                return _hull_pieces(load_points(kept))
    if len(f) > max_faces:
        from graspsearch.meshfile import _decimate

        v, f = _decimate(v, f, max_faces)
    points = _cut_in_time(v, f, threshold, seed, max_pieces, timeout)
    if points is None:  # CoACD ran out of time: the engine collides the body's hull
        warnings.warn(
            f"convex_pieces: the decomposition of a body of {len(f)} triangles took more than {timeout:g} s "
            "and was stopped; the physics engine collides its convex hull instead",
            stacklevel=2,
        )
        points = [np.asarray(body.convex_hull.vertices, dtype=np.float64)]
        cached = None if cached is None else hull_kept
    pieces = _hull_pieces(points)
    if cached is not None:
        try:  # written whole, then renamed: a reader never sees half a file
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_suffix(f".{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                save_points(fh, points)
            os.replace(tmp, cached)
        except OSError:
            pass
    return pieces


def _cut_in_time(v: np.ndarray, f: np.ndarray, threshold: float, seed: int, max_pieces: int, timeout: float):
    """CoACD's pieces (their points) of the body ``v``, ``f`` by ``python -m graspsearch._cut``, or None
    when it did not finish within ``timeout`` seconds (the process is killed); ValueError when it failed."""
    import io
    import subprocess
    import sys

    buf = io.BytesIO()
    np.savez(
        buf, v=v, f=f, threshold=np.float64(threshold), seed=np.int64(seed), max_pieces=np.int64(max_pieces)
    )
    env = dict(os.environ)  # the child imports this very package, wherever it was imported from here
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        done = subprocess.run(
            [sys.executable, "-m", "graspsearch._cut"],
            input=buf.getvalue(),
            capture_output=True,
            timeout=timeout,
            env=env,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return None
    if done.returncode != 0:
        last = (done.stderr.decode("utf-8", "replace").strip().splitlines() or ["no message"])[-1]
        raise ValueError(
            f"convex_pieces: the decomposition failed (exit {done.returncode}: {last[:300]}); this is a "
            "failure of graspsearch's own processing, not necessarily of the file"
        )
    return load_points(io.BytesIO(done.stdout))


def _spans_solid(points: np.ndarray, tol: float) -> bool:
    """Whether ``points`` (k, 3) span a solid: at least 4, and their spread along each principal axis, the
    singular values of the centred points, above ``tol``."""
    return len(points) >= 4 and np.linalg.matrix_rank(points - points.mean(axis=0), tol=tol) == 3


def _hull_pieces(points: list[np.ndarray]) -> tuple[trimesh.Trimesh, ...]:
    """The convex hulls of the decomposition's point sets that have volume."""
    pieces = []
    for pv in points:  # one step per piece
        if _spans_solid(pv, 1e-9):
            pieces.append(trimesh.convex.convex_hull(pv))
    if not pieces:
        raise ValueError("convex_pieces: the decomposition gave no piece with volume (graspsearch's failure)")
    return tuple(pieces)


def default_cache_dir() -> Path | None:
    """Where the commands keep decompositions: ``$XDG_CACHE_HOME/graspsearch/pieces`` (``~/.cache`` when
    the variable is not set); None when there is no home directory either (then nothing is kept)."""
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except (KeyError, RuntimeError):  # no HOME and no password entry
            return None
    return Path(base) / "graspsearch" / "pieces"


def physical_pieces(
    bodies, *, threshold: float = 0.02, seed: int = 0, cache_dir: str | Path | None = None
) -> tuple[tuple[trimesh.Trimesh, ...], trimesh.Trimesh | None]:
    """What :func:`settle` needs of an object made of ``bodies`` (meshes, metres): ``(pieces, surface)``.

    Convex bodies are pieces as they are; each other body is cut into convex pieces (:func:`convex_pieces`).
    ``surface`` is None when every body is convex (the pieces are then the object, as a part stored as
    overlapping convex bodies is), else all the bodies concatenated: the object's true surface, which the
    pieces only approximate (render and judge that; the engine collides the pieces). A closed body wound
    inside out is turned outwards first. A body with no volume (flat, or fewer than 4 corners: a sliver or
    a speck a scan holds) is part of the surface but of no piece; a ValueError when no body has volume.
    ``cache_dir``: see :func:`convex_pieces`."""
    bodies = (bodies,) if isinstance(bodies, trimesh.Trimesh) else tuple(bodies)
    if not bodies or not all(isinstance(b, trimesh.Trimesh) and len(b.faces) for b in bodies):
        raise ValueError("physical_pieces: bodies must be non-empty trimesh.Trimesh meshes")
    pieces: list[trimesh.Trimesh] = []
    outward: list[trimesh.Trimesh] = []
    exact = True
    for b in bodies:  # one step per body
        with np.errstate(invalid="ignore", divide="ignore"):  # trimesh's centre of mass of a closed speck
            inside_out = b.is_watertight and b.volume < 0  # of no volume is 0 / 0: not the file's fault
        if inside_out:
            b = b.copy()
            b.invert()
        outward.append(b)
        if not _has_volume(b):  # a sliver or a speck of a scan: rendered with the rest, collides as nothing
            exact = False
            continue
        cut = convex_pieces(b, threshold=threshold, seed=seed, cache_dir=cache_dir)
        exact &= cut[0] is b
        pieces.extend(cut)
    if not pieces:
        raise ValueError(
            f"no body of the {len(bodies)} has volume (each is flat, or has fewer than 4 corners): a "
            "sheet cannot be simulated"
        )
    surface = None if exact else trimesh.util.concatenate([b.copy() for b in outward])
    return tuple(pieces), surface


def _has_volume(body: trimesh.Trimesh) -> bool:
    """Whether ``body``'s corners span a solid: at least 4 of them, not all within 1 um of one plane."""
    v = np.unique(np.asarray(body.vertices, dtype=np.float64), axis=0)
    return _spans_solid(v, 1e-6 * math.sqrt(len(v)))  # an RMS distance of 1 um from the best plane


def _check_objects(objects) -> list[tuple[trimesh.Trimesh, ...]]:
    out = []
    if len(objects) == 0:
        raise ValueError("objects must hold at least one object")
    for i, obj in enumerate(objects):
        if isinstance(obj, trimesh.Trimesh):
            pieces = (obj,)
        elif isinstance(obj, Sequence):
            pieces = tuple(obj)
        else:
            raise ValueError(f"objects[{i}] must be a mesh or a sequence of meshes, got {type(obj).__name__}")
        if not pieces:
            raise ValueError(f"objects[{i}] has no pieces")
        for j, p in enumerate(pieces):
            if not isinstance(p, trimesh.Trimesh):
                raise ValueError(f"objects[{i}][{j}] must be a trimesh.Trimesh, got {type(p).__name__}")
            v = np.asarray(p.vertices)
            if len(v) < 4 or not np.isfinite(v).all():
                raise ValueError(f"objects[{i}][{j}] needs at least 4 finite vertices")
            if not _spans_solid(v, 1e-6):
                raise ValueError(f"objects[{i}][{j}] is flat: a piece must have volume")
            if not p.is_convex:  # the engine would collide its convex hull, silently
                raise ValueError(
                    f"objects[{i}][{j}] is not convex: the engine collides only a piece's convex hull; cut "
                    "the object into convex pieces first (physical_pieces)"
                )
        out.append(pieces)
    return out


def _fmt(a: np.ndarray) -> str:
    return " ".join(f"{x:.9g}" for x in np.asarray(a, dtype=np.float64).ravel())


def _mjcf(local: list[tuple[np.ndarray, ...]], starts: np.ndarray, p: SettleParams) -> str:
    """The model: ``local`` pieces' vertices per object (object frame), start poses (k, 4, 4)."""
    assets, bodies = [], []
    for i, pieces in enumerate(local):  # one step per object (and piece), not per vertex
        geoms = []
        for j, v in enumerate(pieces):
            assets.append(f'<mesh name="m{i}_{j}" vertex="{_fmt(v)}"/>')
            geoms.append(f'<geom type="mesh" mesh="m{i}_{j}"/>')
        pos = starts[i, :3, 3]
        quat = _quat(starts[i, :3, :3])
        bodies.append(
            f'<body name="o{i}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">'
            f'<joint type="free" damping="{p.damping}"/>{"".join(geoms)}</body>'
        )
    # the solver's arena: MuJoCo's default ran out on a heap of 8 nuts (329 contacts among 100 pieces)
    memory = min(max(64, 2 * len(assets)), 1024)
    return (
        '<mujoco model="heap">'
        f'<size memory="{memory}M"/>'
        f'<option timestep="{p.timestep}" integrator="implicitfast" cone="elliptic" noslip_iterations="3"/>'
        f'<default><geom density="{p.density}" friction="{p.friction} 0.005 0.0001" condim="4"'
        ' solref="0.004 1" solimp="0.95 0.99 0.0005"/></default>'
        f"<asset>{''.join(assets)}</asset>"
        "<worldbody>"
        f'<geom name="base" type="plane" size="0 0 1" pos="0 0 {p.base_z}"/>'
        f"{''.join(bodies)}"
        "</worldbody></mujoco>"
    )


def _quat(r: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) of a rotation matrix (3, 3)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).ravel())
    return q


def _drops(local, rng: np.random.Generator, p: SettleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each object's random orientation (k, 3, 3), horizontal start (k, 2) over the drop disc, and the
    heights (k, 2) of its lowest and highest vertex over its centre in that orientation."""
    k = len(local)
    rots = np.empty((k, 3, 3))
    xy = np.empty((k, 2))
    span = np.empty((k, 2))
    for i, pieces in enumerate(local):  # one step per object
        rots[i] = random_rotation(rng)
        vz = np.vstack(pieces) @ rots[i][2]
        span[i] = vz.min(), vz.max()
        r = p.drop_radius * math.sqrt(rng.random())
        a = rng.uniform(0.0, 2 * math.pi)
        xy[i] = p.center[0] + r * math.cos(a), p.center[1] + r * math.sin(a)
    return rots, xy, span


def settle(
    objects: Sequence[Sequence[trimesh.Trimesh] | trimesh.Trimesh],
    rng: np.random.Generator,
    params: SettleParams | None = None,
) -> SettleResult:
    """Drop ``objects`` onto the base plane and let them come to rest.

    Parameters
    ----------
    objects : per object, its convex closed pieces (``trimesh.Trimesh``, metres, any frame; a single mesh
        is one piece). Each object is re-centred on its pieces' mean vertex before the drop.
    rng : the source of the start poses; the same state gives the same heap
    params : drop and simulation parameters

    Returns
    -------
    SettleResult with the settled pieces and poses, whether everything is at rest, the largest
    interpenetration (measured on the true pieces, not by the engine) and the lowest height.

    Raises
    ------
    ValueError
        no objects, a piece that is not a mesh, has fewer than 4 finite vertices or no volume, or is not
        convex (:func:`physical_pieces` cuts an object into convex pieces).
    """
    import mujoco

    p = params or SettleParams()
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    objs = _check_objects(objects)
    centres = [np.vstack([np.asarray(q.vertices) for q in pieces]).mean(axis=0) for pieces in objs]
    local = [
        tuple(np.asarray(q.vertices, dtype=np.float64) - c for q in pieces)
        for pieces, c in zip(objs, centres, strict=True)
    ]
    k = len(objs)
    rots, xy, span = _drops(local, rng, p)
    # objects wait far from the heap, held still, and are released one at a time just above the heap
    # once everything released so far is at rest (a heap, not a scatter of parts bouncing off each other)
    parked = np.repeat(np.eye(4)[None], k, axis=0)
    parked[:, 0, 3] = p.center[0] + 1.0 + 0.3 * np.arange(k)
    parked[:, 1, 3] = p.center[1] + 2.0
    parked[:, 2, 3] = p.base_z + 1.0
    model = mujoco.MjModel.from_xml_string(_mjcf(local, parked, p))
    data = mujoco.MjData(model)
    bid = np.array([model.body(f"o{i}").id for i in range(k)])
    jq = np.array([model.jnt_qposadr[model.body_jntadr[b]] for b in bid])
    jv = np.array([model.jnt_dofadr[model.body_jntadr[b]] for b in bid])
    hold_q = np.array([data.qpos[q : q + 7] for q in jq])
    all_verts = [np.vstack(pieces) for pieces in local]
    steps_rest = max(int(round(p.rest_time / p.timestep)), 1)
    n_max = int(round(p.max_time / p.timestep))
    n_moving = max(int(round(p.max_time_moving / p.timestep)), n_max)
    n_min = int(round(p.min_time / p.timestep))
    n_obj = int(round(p.max_time_each / p.timestep))
    chunk = 10
    # the poses after each of the last chunks, spanning rest_time: how far each body strays in that window
    window: collections.deque[np.ndarray] = collections.deque(maxlen=max(steps_rest // chunk, 1) + 1)
    released = 0
    since = 0  # steps since the last release
    still = 0
    speed = np.zeros(k)
    spin = np.zeros(k)
    n = 0
    while n < n_moving:  # one step per chunk of simulation steps (the engine integrates all bodies at once)
        if n >= n_max and released == k and (still >= steps_rest or _rested(window, p)):
            break  # at rest (on average) by max_time: as it is
        if released < k and (released == 0 or still >= steps_rest or since >= n_obj):
            i = released
            top = p.base_z
            if released:
                cur = _body_poses(data, bid[:released])
                top = max(float((_apply(cur[j], all_verts[j])[:, 2]).max()) for j in range(released))
            data.qpos[jq[i] : jq[i] + 3] = (xy[i, 0], xy[i, 1], top + p.drop_gap - span[i, 0])
            data.qpos[jq[i] + 3 : jq[i] + 7] = _quat(rots[i])
            data.qvel[jv[i] : jv[i] + 6] = 0.0
            released += 1
            since = still = 0
        mujoco.mj_step(model, data, nstep=chunk)
        n += chunk
        since += chunk
        for j in range(released, k):  # the waiting objects stay where they are
            data.qpos[jq[j] : jq[j] + 7] = hold_q[j]
            data.qvel[jv[j] : jv[j] + 6] = 0.0
        qv = np.array([data.qvel[d : d + 6] for d in jv[:released]])
        speed = np.zeros(k)
        speed[:released] = np.linalg.norm(qv[:, :3], axis=1)
        spin = np.zeros(k)
        spin[:released] = np.linalg.norm(qv[:, 3:], axis=1)
        calm = (speed[:released] < p.rest_linear).all() and (spin[:released] < p.rest_angular).all()
        still = still + chunk if calm else 0
        if released == k:
            window.append(_body_poses(data, bid))
        if released == k and still >= steps_rest and since >= n_min:
            break
    poses = _body_poses(data, bid)
    pieces = tuple(
        tuple(
            trimesh.Trimesh(_apply(poses[i], v), np.asarray(q.faces), process=False)
            for q, v in zip(objs[i], local[i], strict=True)
        )
        for i in range(k)
    )
    meshes = tuple(trimesh.util.concatenate(list(ps)) for ps in pieces)
    depth = penetration_depths(pieces, rng, n_samples=p.margin_check)
    low = min(float(np.asarray(m.vertices)[:, 2].min()) for m in meshes) - p.base_z
    return SettleResult(
        poses=poses,
        pieces=pieces,
        meshes=meshes,
        at_rest=bool(released == k and (still >= steps_rest or _rested(window, p))),
        sim_time=n * p.timestep,
        max_speed=speed.copy(),
        max_penetration=float(depth.max()) if depth.size else 0.0,
        min_height=low,
        max_spin=spin.copy(),
    )


def _rested(window: collections.deque, p: SettleParams) -> bool:
    """A full window of poses (spanning ``rest_time``) in which every body stayed in place on average."""
    return len(window) == window.maxlen and net_motion_at_rest(list(window), p.rest_time, p)


def net_motion_at_rest(window: Sequence[np.ndarray], dt: float, params: SettleParams) -> bool:
    """Whether every body stays, through ``window`` (the (k, 4, 4) poses of k bodies at successive
    instants spanning ``dt`` seconds), within ``rest_linear * dt`` metres and ``rest_angular * dt``
    radians of its first pose: at rest on average over the window whatever its speed at an instant (a
    body vibrating in place), and not at rest when it rocks or creeps further than that."""
    w = np.asarray(window, dtype=np.float64)  # (t, k, 4, 4)
    moved = np.linalg.norm(w[:, :, :3, 3] - w[0, :, :3, 3], axis=-1)
    # trace(first^T after) of every body at every instant
    cos = (np.einsum("kji,tkji->tk", w[0, :, :3, :3], w[:, :, :3, :3]) - 1.0) / 2.0
    turned = np.arccos(np.clip(cos, -1.0, 1.0))
    return bool((moved <= params.rest_linear * dt).all() and (turned <= params.rest_angular * dt).all())


def _body_poses(data, bid: np.ndarray) -> np.ndarray:
    out = np.repeat(np.eye(4)[None], len(bid), axis=0)
    out[:, :3, :3] = data.xmat[bid].reshape(-1, 3, 3)
    out[:, :3, 3] = data.xpos[bid]
    return out


def _apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ m[:3, :3].T + m[:3, 3]


def _halfspaces(piece: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals (f, 3) and offsets (f,) of a convex piece: inside where n . x < d."""
    hull = piece if piece.is_convex else piece.convex_hull
    n = np.asarray(hull.face_normals, dtype=np.float64)
    d = np.einsum("ij,ij->i", n, np.asarray(hull.vertices)[np.asarray(hull.faces)[:, 0]])
    return n, d


def penetration_depths(
    objects: Sequence[Sequence[trimesh.Trimesh]], rng: np.random.Generator, *, n_samples: int = 2000
) -> np.ndarray:
    """(k, k) float64 metres: how deep object i's surface reaches into object j (0 when apart, 0 on the
    diagonal), over i's vertices and ``n_samples`` points sampled on its faces, against the half-spaces of
    each of j's convex pieces (the depth of a point inside a convex piece is its distance to the nearest
    face plane)."""
    k = len(objects)
    out = np.zeros((k, k))
    pts = []
    for pieces in objects:  # one step per object
        m = trimesh.util.concatenate(list(pieces))
        s, _ = trimesh.sample.sample_surface(m, n_samples, seed=int(rng.integers(2**31)))
        pts.append(np.vstack([np.asarray(m.vertices), s]))
    boxes = [np.array([p.min(axis=0), p.max(axis=0)]) for p in pts]
    for j, pieces in enumerate(objects):
        planes = [_halfspaces(q) for q in pieces]
        for i in range(k):
            if i == j or (boxes[i][0] > boxes[j][1]).any() or (boxes[i][1] < boxes[j][0]).any():
                continue
            best = 0.0
            for n, d in planes:  # one step per piece: all points against all its planes at once
                depth = (d[None, :] - pts[i] @ n.T).min(axis=1)
                best = max(best, float(depth.max(initial=0.0)))
            out[i, j] = best
    return out
