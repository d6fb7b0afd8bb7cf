"""Stage 7: remove the degenerate elements an operation made (placeholder: identity)."""


def cleanup(mesh):
    return mesh
