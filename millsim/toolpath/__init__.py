"""Toolpaths: the G-code interpreter (LinuxCNC dialect) and arc linearisation.

    program = parse_program(path, tool_table={1: 10.0})
    for move in program.moves:
        points = linearize(move, tolerance=0.01)   # (k, 3) float64, chords of arcs

See `gcode` for the coordinate conventions (controlled point, G54 frame, mm) and `arcs` for the
arc conventions.
"""
from millsim.toolpath.arcs import (
           DEFAULT_ARC_TOLERANCE,
           arc_geometry,
           arc_points,
           linearize,
)
from millsim.toolpath.gcode import (
           COORDINATE_SYSTEMS,
           Move,
           Program,
           ToolChange,
           parse_program,
)

__all__ = ["parse_program", "Program", "Move", "ToolChange", "COORDINATE_SYSTEMS",
           "linearize", "arc_geometry", "arc_points", "DEFAULT_ARC_TOLERANCE"]
