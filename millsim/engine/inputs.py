"""The engine's inputs: a mesh given as a `Mesh`, a `trimesh.Trimesh` or a `(vertices, faces)`
pair, converted and checked before any stage runs (`as_mesh`, `validate`)."""
import numpy as np

from millsim.engine.cleanup import zero_area_mask
from millsim.engine.topology import half_edge_status
from millsim.errors import InputError
from millsim.geometry.mesh import Mesh
from millsim.geometry.predicates import MAX_MAGNITUDE, MIN_MAGNITUDE


def as_mesh(obj, name="mesh") -> Mesh:
    """Convert a Mesh, a trimesh.Trimesh or a (vertices, faces) pair, checking shapes and dtypes."""
    if isinstance(obj, Mesh):
        vertices, faces = obj.vertices, obj.faces
    elif hasattr(obj, "vertices") and hasattr(obj, "faces"):
        vertices, faces = np.asarray(obj.vertices), np.asarray(obj.faces)
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        vertices, faces = np.asarray(obj[0]), np.asarray(obj[1])
    else:
        raise InputError(f"{name}: expected a Mesh, a trimesh.Trimesh or (vertices, faces), got {type(obj).__name__}")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{name}: vertices must have shape (n, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"{name}: faces must have shape (m, 3), got {faces.shape}")
    if not np.issubdtype(vertices.dtype, np.floating) and not np.issubdtype(vertices.dtype, np.integer):
        raise InputError(f"{name}: vertices must be numbers, got dtype {vertices.dtype}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise InputError(f"{name}: faces must be integers, got dtype {faces.dtype}")
    vertices = vertices.astype(np.float64)
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{name}: vertices contain NaN or infinity")
    magnitude = np.abs(vertices)
    if np.any((magnitude != 0) & ((magnitude < MIN_MAGNITUDE) | (magnitude > MAX_MAGNITUDE))):
        raise InputError(f"{name}: coordinates must be 0 or between 2**-200 and 2**200 in magnitude "
                         "(the exact predicates' range)")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"{name}: face indices out of range 0..{len(vertices) - 1}")
    return Mesh(vertices, faces.astype(np.int64))


def validate(mesh: Mesh, name="mesh") -> None:
    """Raise InputError unless the mesh is closed and consistently oriented, without
    repeated corners in a face or zero-area faces."""
    f = mesh.faces
    if len(f) == 0:
        return
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        raise InputError(f"{name}: a face repeats a vertex")
    status, count = half_edge_status(f, len(mesh.vertices))
    if status == 1:
        raise InputError(f"{name}: not oriented ({count} directed edges appear more than once)")
    if status == 2:
        raise InputError(f"{name}: not closed or not oriented ({count} half-edges without exactly one twin)")
    degenerate = int(zero_area_mask(mesh.vertices, f).sum())
    if degenerate:
        raise InputError(f"{name}: {degenerate} zero-area triangles")
