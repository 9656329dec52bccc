"""The workspace a plan runs in, shared by the simulator and the robot path: the table and object geometry.

What a plan's object may be (kinds, sizes, mass, friction, meshes: `validate_object`), how it rests on the
table (`object_half_height`, `rest_heights`, `object_radius`), and the table the simulated scene builds
(`TABLE_*`, `table_extents`). Pure numpy: checking a plan on the robot needs no simulator.
"""

from __future__ import annotations

import numpy as np

from coorgrasp_rt.types import ObjectSpec

TABLE_TOP_Z = 0.0

# Sizes are full extents in metres: box (x, y, z), cylinder (radius, height), sphere (radius,),
# capsule (radius, cylinder length; it lies on the table with its axis along the object's x, its
# only stable rest), ellipsoid (semi-axes a, b, c; c vertical, stable on the table when c < a, b),
# mesh (bounding-box extents x, y, z; geometry in `ObjectSpec.mesh`).
OBJECT_KINDS: dict[str, int] = {
    "box": 3,
    "cylinder": 2,
    "sphere": 1,
    "capsule": 2,
    "ellipsoid": 3,
    "mesh": 3,
}

DEFAULT_OBJECTS: dict[str, ObjectSpec] = {
    "box": ObjectSpec("box", (0.06, 0.07, 0.10)),
    "cylinder": ObjectSpec("cylinder", (0.035, 0.10)),
    "sphere": ObjectSpec("sphere", (0.04,)),
}
DEFAULT_OBJECT = "box"
"""The built-in object a run uses when neither its options nor its plan name one."""

# Where the planner expects the object by default (on the table, in reach below the home pose).
DEFAULT_OBJECT_XY = (-0.10, 0.50)
# The table: a box centred under the default object position, its top at TABLE_TOP_Z.
TABLE_CENTRE_XY = DEFAULT_OBJECT_XY
TABLE_HALF_SIZE = (0.35, 0.35, 0.02)  # [m] half extents x, y, thickness

MAX_OBJECT_SIZE = 0.5  # [m] the largest size value of a simulated object
MAX_MESH_VERTICES = 20_000  # per part; a sanity bound (MuJoCo's hull of more is slow to compile)


class SceneError(ValueError):
    """An object or scene description that cannot be built; `field` names the object's entry at fault."""

    def __init__(self, message: str, field: str = "object") -> None:
        super().__init__(message)
        self.field = field


def _validate_mesh(spec: ObjectSpec) -> None:
    if not spec.mesh:
        raise SceneError("a 'mesh' object needs at least one MeshPart in `mesh`", "object.mesh")
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i, part in enumerate(spec.mesh):
        if len(part.vertices) % 3 or len(part.faces) % 3:
            raise SceneError(f"mesh part {i}: vertices and faces must be flat triples", f"object.mesh[{i}]")
        v = part.vertex_array()
        if not 4 <= len(v) <= MAX_MESH_VERTICES:
            raise SceneError(f"mesh part {i}: {len(v)} vertices (need 4 … {MAX_MESH_VERTICES})", f"object.mesh[{i}]")
        if not np.all(np.isfinite(v)):
            raise SceneError(f"mesh part {i}: vertices must be finite", f"object.mesh[{i}].vertices")
        if part.faces and (min(part.faces) < 0 or max(part.faces) >= len(v)):
            raise SceneError(f"mesh part {i}: face indices outside [0, {len(v)})", f"object.mesh[{i}].faces")
        if np.linalg.matrix_rank(v - v.mean(axis=0), tol=1e-6) < 3:
            raise SceneError(f"mesh part {i}: vertices are (nearly) coplanar: no volume", f"object.mesh[{i}].vertices")
        lo, hi = np.minimum(lo, v.min(axis=0)), np.maximum(hi, v.max(axis=0))
    if not np.allclose(hi - lo, spec.size, atol=1e-5):
        extents = (hi - lo).round(6).tolist()
        raise SceneError(f"mesh size {list(spec.size)} must be the bounding-box extents {extents}", "object.size")


def validate_object(spec: ObjectSpec) -> None:
    if spec.kind not in OBJECT_KINDS:
        raise SceneError(f"object kind {spec.kind!r} is unknown (known: {', '.join(OBJECT_KINDS)})", "object.kind")
    want = OBJECT_KINDS[spec.kind]
    if len(spec.size) != want:
        raise SceneError(f"object {spec.kind!r} needs {want} size values, got {list(spec.size)}", "object.size")
    if not all(np.isfinite(spec.size)) or min(spec.size) <= 0 or max(spec.size) > MAX_OBJECT_SIZE:
        raise SceneError(
            f"object size {list(spec.size)} must be positive and at most {MAX_OBJECT_SIZE} m", "object.size"
        )
    if not (np.isfinite(spec.mass) and 0 < spec.mass <= 5):
        raise SceneError(f"object mass {spec.mass} kg must be in (0, 5]", "object.mass")
    if not (np.isfinite(spec.friction) and 0 < spec.friction <= 3):
        raise SceneError(f"object friction {spec.friction} must be in (0, 3]", "object.friction")
    if spec.kind == "mesh":
        _validate_mesh(spec)
    elif spec.mesh is not None:
        raise SceneError(f"object kind {spec.kind!r} takes no mesh (use kind 'mesh')", "object.mesh")


def object_half_height(spec: ObjectSpec) -> float:
    """Height of the object's frame origin above the table when it rests upright on it."""
    size = spec.size
    if spec.kind == "box":
        return size[2] / 2
    if spec.kind == "cylinder":
        return size[1] / 2
    if spec.kind == "capsule":
        return size[0]  # lying on its side
    if spec.kind == "mesh":
        return -min(float(part.vertex_array()[:, 2].min()) for part in spec.mesh or ())
    return size[-1]  # sphere radius, ellipsoid's vertical semi-axis


def table_extents() -> tuple[tuple[float, float], tuple[float, float]]:
    """The table top's x and y ranges [m] (world frame): where an object can rest."""
    (cx, cy), (hx, hy, _) = TABLE_CENTRE_XY, TABLE_HALF_SIZE
    return (cx - hx, cx + hx), (cy - hy, cy + hy)


def object_radius(spec: ObjectSpec) -> float:
    """Radius [m] of the smallest ball about the object's frame origin that holds the whole object."""
    s = spec.size
    if spec.kind == "box":
        return float(np.linalg.norm(s)) / 2
    if spec.kind == "cylinder":
        return float(np.hypot(s[0], s[1] / 2))
    if spec.kind == "capsule":
        return s[0] + s[1] / 2
    if spec.kind == "mesh":
        return max(float(np.linalg.norm(part.vertex_array(), axis=1).max()) for part in spec.mesh or ())
    return max(s)  # sphere radius, ellipsoid's largest semi-axis


def rest_heights(spec: ObjectSpec) -> tuple[float, float]:
    """Lowest and highest height [m] of the object's frame origin above the table top when it rests on it.

    Any orientation counts (a plan may lay a box on its side): the origin is at least the smallest
    half extent up (0 for a mesh, whose origin can lie outside its hull) and at most `object_radius`.
    """
    s = spec.size
    if spec.kind == "box":
        low = min(s) / 2
    elif spec.kind == "cylinder":
        low = min(s[0], s[1] / 2)
    elif spec.kind == "mesh":
        low = 0.0
    else:
        low = min(s) if spec.kind != "capsule" else s[0]  # sphere, ellipsoid; a capsule rests on its side
    return float(low), object_radius(spec)
