"""The G-code interpreter: every feature, every error with file and line, fuzzing, real programs, rs274.

The LinuxCNC comparisons need rs274 (see tests/gcode_reference.py) and skip without it; the real
programs live in ../shared/gcode/ and their tests skip when that folder is absent.
"""
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gcode_reference
from millsim.errors import GCodeError, InputError
from millsim.toolpath import arc_geometry, linearize, parse_program
from millsim.toolpath.gcode import normalize_line

DATA = Path(__file__).parent / "data" / "gcode"
SHARED = Path(__file__).resolve().parents[2] / "shared" / "gcode"   # ../shared/gcode from the repo
REAL_PROGRAMS = ["3D_Chips.ngc", "bear.nc", "cameo.nc", "wave.gcode", "heart.ngc", "cutout.ngc",
                 "3dtest.ngc", "arcspiral.ngc", "slant_test.nc"]


def run(text, **kwargs):
    return parse_program(text, filename="t.ngc", **kwargs)


def ends(text, **kwargs):
    return [m.end for m in run(text, **kwargs).moves]


def real_program(name):
    path = SHARED / name
    if not path.is_file():
        pytest.skip(f"{path} is not available")
    return path


# ================================================================ motion, modes, positions
def test_rapid_feed_and_modal_motion():
    program = run("G0 X1 Y2 Z3\nG1 F100 X4\nY5\nZ6\nG0 X0\nY1\nM2\n")
    assert [m.kind for m in program.moves] == ["rapid", "feed", "feed", "feed", "rapid", "rapid"]
    assert [m.end for m in program.moves] == [(1, 2, 3), (4, 2, 3), (4, 5, 3), (4, 5, 6), (0, 5, 6), (0, 1, 6)]
    assert [m.line for m in program.moves] == [1, 2, 3, 4, 5, 6]
    starts = [m.start for m in program.moves]
    assert starts[1:] == [m.end for m in program.moves][:-1]


def test_start_position_and_default():
    assert run("G0 X1\nM2").moves[0].start == (0.0, 0.0, 0.0)
    program = run("G0 X1\nM2", start=(5, 6, 7))
    assert program.moves[0].start == (5.0, 6.0, 7.0)
    assert program.moves[0].end == (1.0, 6.0, 7.0)


def test_motion_words_without_axes_make_zero_length_moves():
    # rs274 emits these too (STRAIGHT_TRAVERSE / STRAIGHT_FEED to the current point).
    program = run("G0 X1\nG0\nG1 F10\nM2")
    assert [(m.kind, m.start, m.end) for m in program.moves[1:]] == [
        ("rapid", (1, 0, 0), (1, 0, 0)), ("feed", (1, 0, 0), (1, 0, 0))]


def test_incremental_and_absolute():
    assert ends("G91 G0 X1 Y1\nX1\nG90 X0\nM2") == [(1, 1, 0), (2, 1, 0), (0, 1, 0)]


def test_inches_convert_coordinates_offsets_and_feed():
    program = run("G20 G0 X1 Y-0.5\nG1 F10 Z-0.1\nG2 X2 Y-0.5 I0.5 J0\nG21 G1 X1\nM2")
    moves = program.moves
    assert moves[0].end == pytest.approx((25.4, -12.7, 0.0))
    assert moves[1].feed == pytest.approx(254.0)
    assert moves[2].end == pytest.approx((50.8, -12.7, -2.54))
    assert moves[2].center == pytest.approx((38.1, -12.7, -2.54))
    assert moves[3].end == pytest.approx((1.0, -12.7, -2.54))
    assert moves[3].feed == pytest.approx(254.0)   # the feed is physical and survives G21


def test_feed_on_a_units_line_is_read_in_the_previous_units():
    # LinuxCNC sets F before it executes G20/G21 on the same line.
    moves = run("G21\nG20 F10 G1 X1\nG21 F10 X2\nM2").moves
    assert moves[0].feed == pytest.approx(10.0) and moves[0].end[0] == pytest.approx(25.4)
    assert moves[1].feed == pytest.approx(254.0) and moves[1].end[0] == pytest.approx(2.0)


def test_modal_state_is_carried_on_moves():
    program = run("T2 M6 S1200 M3 M8\nG1 F500 X1\nM4\nX2\nM5 M9\nX3\nM3\nT1 M6\nX4\nM2")
    states = [(m.tool, m.spindle, m.spindle_speed, m.feed) for m in program.moves]
    # M6 runs before M3 on its line, and a tool change stops the spindle (as LinuxCNC).
    assert states == [(2, "cw", 1200, 500), (2, "ccw", 1200, 500), (2, "off", 1200, 500),
                      (1, "off", 1200, 500)]


# ===================================================================================== arcs
def test_arc_ijk_in_each_plane():
    program = run("F100\nG17 G0 X10\nG3 X0 Y10 I-10\nG18 G0 X0 Y0 Z0\nG2 X20 Z0 I10 K0\n"
                  "G19 G0 X0 Y0 Z0\nG3 Y20 Z0 J10 K0\nM2")
    xy, xz, yz = [m for m in program.moves if m.kind == "arc"]
    assert (xy.plane, xy.clockwise, xy.center) == ("XY", False, (0, 0, 0))
    assert (xz.plane, xz.clockwise, xz.center) == ("XZ", True, (10, 0, 0))
    assert (yz.plane, yz.clockwise, yz.center) == ("YZ", False, (0, 10, 0))
    assert arc_geometry(xy).sweep == pytest.approx(math.pi / 2)
    assert arc_geometry(xz).sweep == pytest.approx(math.pi)


def test_arc_r_form_short_and_long():
    short, long_ = run("F100\nG0 X0 Y0\nG2 X10 Y0 R10\nG0 X0 Y0\nG2 X10 Y0 R-10\nM2").moves[1::2]
    assert short.center == pytest.approx((5.0, -math.sqrt(75.0), 0.0))
    assert long_.center == pytest.approx((5.0, math.sqrt(75.0), 0.0))
    assert arc_geometry(short).sweep < math.pi < arc_geometry(long_).sweep


def test_full_circle_helix_and_turns():
    program = run("F100 G0 X10\nG3 I-10 Z-3 P3\nG2 I-10\nM2")
    helix, circle = program.moves[1:]
    assert helix.end == (10, 0, -3) and helix.turns == 3
    assert arc_geometry(helix).sweep == pytest.approx(6 * math.pi)
    assert arc_geometry(circle).sweep == pytest.approx(2 * math.pi)
    points = linearize(helix, 0.01)
    assert points[-1].tolist() == [10, 0, -3]
    assert np.allclose(np.hypot(points[:, 0] + 0.0, points[:, 1]), 10.0)


def test_modal_arcs_and_missing_offsets_default_to_zero():
    # "I1" alone continues G2 (LinuxCNC's enhance_block); the missing J is 0 in G91.1.
    program = run("F100\nG2 X2 I1\nX0 I-1\nI1\nM2")
    assert [m.kind for m in program.moves] == ["arc"] * 3
    assert [m.center for m in program.moves] == [(1, 0, 0), (1, 0, 0), (1, 0, 0)]


def test_absolute_and_incremental_arc_centres():
    inc = run("F100 G0 X30\nG2 X10 I-10\nM2").moves[1]
    absolute = run("F100 G0 X30\nG90.1 G2 X10 I20 J0\nM2").moves[1]
    assert inc.center == absolute.center == (20, 0, 0)
    with pytest.raises(GCodeError, match="J word missing in absolute center arc"):
        run("F100 G0 X30\nG90.1 G2 X10 I20\nM2")


def test_incremental_arc_end_and_centre():
    move = run("F100 G0 X5 Y5\nG91 G2 X20 Y0 I10 J0\nM2").moves[1]
    assert move.end == (25, 5, 0) and move.center == (15, 5, 0)


def test_ijk_radius_tolerance_depends_on_units():
    # 0.05 mm of radius difference on a 20 mm arc: too much in mm (0.028 mm and 0.1 %),
    # within LinuxCNC's inch limit (0.00283 in).
    with pytest.raises(GCodeError, match="radius to end of arc differs"):
        run("F100\nG2 X40.05 I20\nM2")
    inch = 0.05 / 25.4
    run(f"G20 F10\nG2 X{40 / 25.4 + inch:.6f} I{20 / 25.4:.6f}\nM2")


def test_arc_turns_with_r_form():
    move = run("F100\nG3 X10 R5 P2\nM2").moves[0]
    assert move.turns == 2 and arc_geometry(move).sweep == pytest.approx(3 * math.pi)


# ============================================================================ tools, offsets
def test_tool_changes_and_tools_used():
    program = run("G0 X1\nT3\nG0 X2\nM6\nG0 X3\nM6 T5\nG0 X4\nM30")
    assert [(m.tool, m.selected_tool) for m in program.moves] == [(0, 0), (0, 3), (3, 3), (5, 5)]
    assert [(c.line, c.tool, c.move_index) for c in program.tool_changes] == [(4, 3, 2), (6, 5, 3)]
    assert program.tools_used == (3, 5)
    assert program.end == "M30" and program.end_line == 8


def test_t_without_m6_selects_the_effective_tool():
    program = run("T2\nG0 X1\nM2")
    move = program.moves[0]
    assert (move.tool, move.selected_tool, move.effective_tool) == (0, 2, 2)
    assert program.tools_used == (2,)


def test_tool_numbers_are_checked_against_a_given_table():
    run("T9 M6\nM2")  # no table: any tool
    with pytest.raises(GCodeError, match="tool 9 not found") as error:
        run("G0 X1\nT9 M6\nM2", tool_table={1: 10.0})
    assert error.value.line == 2


def test_tool_length_offset():
    program = run("T1 M6\nG0 Z5\nG43 H1\nG0 X1\nG53 G0 Z0\nG43 H2\nG0 X2\nG49\nG0 X3\nM2",
                  tool_table={1: 10.0, 2: 25.0})
    moves = program.moves
    assert moves[0].end == (0, 0, 5)
    # G43 moves the controlled point to the tip: same machine position, Z 10 lower.
    assert moves[1].start == (0, 0, -5) and moves[1].end == (1, 0, -5)
    assert moves[1].tool_length_offset == 10.0
    # Machine Z 0 with a 10 mm tool: the tip is at -10.
    assert moves[2].end == (1, 0, -10)
    assert moves[3].start == (1, 0, -25) and moves[3].tool_length_offset == 25.0
    assert moves[4].start == (2, 0, 0) and moves[4].tool_length_offset == 0.0


def test_g43_without_h_uses_the_loaded_tool():
    moves = run("T2 M6\nG43\nG53 G0 Z0\nM2", tool_table={2: 7.0}).moves
    assert moves[0].end == (0, 0, -7) and moves[0].tool_length_offset == 7.0


def test_g43_without_a_table_has_no_effect():
    assert ends("G43 H1\nG0 Z1\nM2") == [(0, 0, 1)]


def test_work_offsets_report_in_the_g54_frame():
    offsets = {"G54": (10, 0, 0), "G55": (20, 5, -1), "G59.3": (0, 0, 3)}
    program = run("G0 X1 Y1 Z1\nG55 G0 X1 Y1 Z1\nG59.3 G0 X1 Y1 Z1\nG54 G0 X1\nM2", work_offsets=offsets)
    assert [m.end for m in program.moves] == [(1, 1, 1), (11, 6, 0), (-9, 1, 4), (1, 1, 4)]
    # Changing the system moves nothing: each move starts where the last one ended.
    assert [m.start for m in program.moves[1:]] == [m.end for m in program.moves[:-1]]
    # Identity when no offsets are given.
    assert ends("G55 G0 X1\nG59 X2\nM2") == [(1, 0, 0), (2, 0, 0)]


def test_g53_machine_coordinates_move_only_named_axes():
    moves = run("G0 X1 Y2 Z3\nG53 G0 X0\nG1 F10 G53 Z0\nM2", work_offsets={"G54": (5, 5, 5)}).moves
    assert moves[1].end == (-5, 2, 3)
    assert moves[2].end == (-5, 2, -5) and moves[2].kind == "feed"


def test_g28_home_direct_and_via_a_point():
    home = (100, 50, 20)
    moves = run("G0 X1 Y2 Z3\nG28\nG0 X1 Y2 Z3\nG28 Z5\nG91 G28 X1\nM2", home=home).moves
    assert [m.end for m in moves] == [
        (1, 2, 3), (1, 2, 3), (100, 50, 20),          # G28: via the current point, then home
        (1, 2, 3), (1, 2, 5), (1, 2, 20),             # G28 Z5: via Z5, home Z only
        (2, 2, 20), (100, 2, 20)]                     # G91 G28 X1: via X+1, home X only
    assert {m.kind for m in moves[1:3]} == {"rapid"}


def test_g28_does_not_change_the_motion_mode():
    moves = run("G1 F10 X1\nG28 X2\nX3\nM2").moves
    assert [m.kind for m in moves] == ["feed", "rapid", "rapid", "feed"]


# ============================================================================== parameters
def test_numbered_and_named_parameters():
    assert ends("#1=2\n#<depth>=-1.5\n#<_safe>=[#1*2.5]\nG0 X#1 Y#<depth> Z#<_safe>\nM2") == [(2, -1.5, 5)]


def test_parameter_assignments_take_effect_at_the_end_of_the_line():
    # #2 gets the old #1; X and Y read the old values (LinuxCNC reads "in parallel").
    assert ends("#1=5\n#1=10 #2=#1 G0 X#1 Y#2\nG0 X#1 Y#2\nM2") == [(5, 0, 0), (10, 5, 0)]


def test_named_parameter_exists_once_its_assignment_is_read():
    # LinuxCNC creates #<a> (value 0) while reading "#<a>=1", before X#<a> is read.
    assert ends("#<a>=1 G0 X#<a>\nG0 X#<a>\nM2") == [(0, 0, 0), (1, 0, 0)]
    with pytest.raises(GCodeError, match=r"#<b> is not defined"):
        run("G0 X#<b> #<b>=1\nM2")


def test_unset_numbered_parameters_read_zero_and_indirection():
    assert ends("#3=2\n#2=7\nG0 X#9 Y##3 Z#[1+1]\nM2") == [(0, 7, 7)]


def test_parameter_names_ignore_case_and_blanks():
    assert ends("#<Tool Depth>=3\nG0 X#<tooldepth>\nM2") == [(3, 0, 0)]


# ============================================================================= expressions
@pytest.mark.parametrize("expression, value", [
    ("[1+2*3]", 7), ("[[1+2]*3]", 9), ("[2**3**2]", 64), ("[8/2/2]", 2), ("[3-2-1]", 0),
    ("[-7 MOD 3]", 2), ("[7 MOD -3]", 1), ("[-1 MOD -3]", 2), ("[2*-1]", -2), ("--1", 1), ("+-1", -1),
    ("[1 EQ 1.00001]", 1), ("[1 EQ 1.0002]", 0), ("[3 NE 3]", 0), ("[2 GT 1]", 1), ("[1 GE 1]", 1),
    ("[1 LT 1]", 0), ("[1.00001 LE 1]", 0), ("[1 AND 0]", 0), ("[1 OR 0]", 1), ("[1 XOR 1]", 0),
    ("[2 GT 1 AND 0 LT 1]", 1), ("[1+2 EQ 3]", 1),
    ("[SIN[30]]", 0.5), ("[COS[60]]", 0.5), ("[TAN[45]]", 1), ("[ASIN[0.5]]", 30), ("[ACOS[0.5]]", 60),
    ("[ATAN[1]/[-1]]", 135), ("ATAN[-1]/[0]", -90), ("[SQRT[16]]", 4), ("[ABS[-4]]", 4),
    ("[ROUND[2.5]]", 3), ("[ROUND[-2.5]]", -3), ("[FIX[-2.5]]", -3), ("[FUP[2.1]]", 3),
    ("[EXP[0]]", 1), ("[LN[EXP[2]]]", 2), ("sin[90]", 1), ("-[1+2]", -3), ("-sin[30]", -0.5),
    ("[EXISTS[#<nope>]]", 0), ("1.", 1), (".5", 0.5), ("+.5", 0.5), ("-0.25", -0.25),
    # Inside one bracket IEEE arithmetic runs on as in C; only values read are checked.
    ("[1 MOD 0 GT 0]", 0), ("[2**2000 GT 1]", 1), ("[EXP[0-2**2000]]", 0), ("[ATAN[2**2000]/[1]]", 90),
])
def test_expression_values(expression, value):
    (x, _, _), = ends(f"G0 X{expression}\nM2")
    assert x == pytest.approx(value, abs=1e-12)


# ======================================================================== syntax and lines
def test_comments_spaces_case_and_line_numbers():
    program = run("N10 g 0 1 f 1 0 0 X 1 . 5 (a comment) y+.5\n"
                  "n20 X2 ; a ;-comment (with parens\n"
                  "N30.5 (MSG, a message) (DEBUG, #1) Z-1\n"
                  "\t  \r\nM2\n")
    assert [m.end for m in program.moves] == [(1.5, 0.5, 0), (2, 0.5, 0), (2, 0.5, -1)]
    assert program.moves[0].feed == 100.0


def test_normalize_line_keeps_comments():
    assert normalize_line("G0 X1 (Keep  Case) ; Rest (") == "g0x1(Keep  Case); Rest ("


def test_block_delete_switch():
    text = "G0 X1\n/G0 Y1\n  / G0 Z1\nM2"
    assert ends(text) == [(1, 0, 0), (1, 1, 0), (1, 1, 1)]
    assert ends(text, block_delete=True) == [(1, 0, 0)]


def test_percent_delimited_program():
    program = run("\n%\nG0 X1\n%\nG0 X2 this line is never read\n")
    assert [m.end for m in program.moves] == [(1, 0, 0)]
    assert (program.end, program.end_line, program.warnings) == ("%", 4, [])


def test_missing_program_end_is_a_warning():
    program = run("G0 X1\nG0 X2\n")
    assert (program.end, program.end_line) == ("EOF", 2)
    assert program.warnings and program.warnings[0][0] == 2
    assert "closing percent" in run("%\nG0 X1\n").warnings[0][1]


def test_nothing_after_m2_is_read():
    program = run("G0 X1 M2\nthis is not G-code\n")
    assert (program.end, program.end_line, len(program.moves)) == ("M2", 1, 1)


def test_accepted_modes_without_geometry():
    text = ("G17 G21 G40 G49 G80 G90 G91.1 G94 G97 G98 G8\nG61\nG61.1\nG64\nG64 P0.1\n"
            "G64 P0.1 Q0.05\nG4 P0.5\nM0\nM1\nM7\nM8\nM9\nM2")
    program = run(text)
    assert program.moves == [] and program.end == "M2"


# ================================================================================== inputs
def test_path_text_and_pathlike_inputs(tmp_path):
    path = tmp_path / "p.ngc"
    path.write_text("G0 X1\nM2\n")
    for source in (path, str(path)):
        program = parse_program(source)
        assert program.filename == str(path) and program.moves[0].end == (1, 0, 0)
    assert parse_program("G0 X1\nM2").filename == "<gcode>"
    with pytest.raises(GCodeError, match="named.ngc:1:"):
        parse_program("G1 X1\n", filename="named.ngc")


@pytest.mark.parametrize("kwargs", [
    dict(start=(0, 0)), dict(start=(0, 0, float("nan"))), dict(home="abc"),
    dict(tool_table={-1: 1.0}), dict(tool_table={"1": 1.0}), dict(tool_table={1: float("inf")}),
    dict(work_offsets={"G60": (0, 0, 0)}), dict(work_offsets={"G55": (0, 0)}),
])
def test_bad_arguments_raise_input_error(kwargs):
    with pytest.raises(InputError):
        run("M2", **kwargs)


# ================================================================================== errors
# (program, line of the error, message fragment, does LinuxCNC's rs274 reject it too?)
ERRORS = [
    ("G0 X1\nG1 X2\nM2", 2, "zero feed rate", True),
    ("F100\nG0 X1\nG2 X4 Y0 I1 J0\nM2", 3, "radius to end of arc differs", True),
    ("F100\nG2 X1 Y0 R1 I1\nM2", 2, "mixed radius-IJK", True),
    ("F100\nG2 X10 R1\nM2", 2, "too small to reach", True),
    ("F100\nG0 X1\nG2 X1 Y0 R5\nM2", 3, "same as end point", True),
    ("F100\nG2 X1 Y1\nM2", 2, "R, I, J, K words all missing", True),
    ("F100\nG2\nM2", 2, "R, I, J, K words all missing", True),
    ("F100\nG3 R5\nM2", 2, "X and Y words missing", True),
    ("F100\nG17 G2 X1 K1\nM2", 2, "K word given for arc in XY", True),
    ("F100\nG18 G2 X1 J1\nM2", 2, "J word given for arc in XZ", True),
    ("F100\nG19 G2 Y1 I1\nM2", 2, "I word given for arc in YZ", True),
    ("F100\nG90.1 G2 X2 I1\nM2", 2, "J word missing in absolute center", True),
    ("F100\nG2 I0 J0\nM2", 2, "zero-radius arc", True),
    ("F100\nG2 X2 I1 P0\nM2", 2, "P value should be 1 or greater", True),
    ("F100\nG2 X2 I1 P1.5\nM2", 2, "P value not an integer", True),
    ("G2 X2 I1\nM2", 1, "zero feed rate", True),
    ("G0 X1\nG4\nM2", 2, "dwell time missing", True),
    ("F1\nG4 P1 G2 X1 I1\nM2", 2, "G4 not allowed with G2", True),
    ("G4 P-1\nM2", 1, "dwell", True),
    ("G7.5 X1\nM2", 1, "unknown G code", True),
    ("G-1\nM2", 1, "negative G code", True),
    ("M100\nM2", 1, "M100", True),
    ("M6.5\nM2", 1, "M code must be an integer", True),
    ("G0 E1\nM2", 1, "E words are not supported", True),
    ("G0 X1e3\nM2", 1, "E words are not supported", True),
    ("G0 X1.2.3\nM2", 1, "bad number format", True),
    ("G0 X.\nM2", 1, "bad number format", True),
    ("G0 X-\nM2", 1, "bad number format", True),
    ("G0 X\nM2", 1, "value is missing", True),
    ("G0 X[1+2\nM2", 1, "unclosed expression", True),
    ("G0 X[1+2]]\nM2", 1, "bad character ']'", True),
    ("G0 X[]\nM2", 1, "bad number format", True),
    ("G0 X[1+]\nM2", 1, "bad number format", True),
    ("G0 X[1 FOO 2]\nM2", 1, "unknown operator", True),
    ("G0 X[1/0]\nM2", 1, "divide by zero", True),
    ("G0 X[1/[2-2]]\nM2", 1, "divide by zero", True),
    ("G0 X[1 MOD 0]\nM2", 1, "not a number", True),
    ("G0 X[SQRT[-1]]\nM2", 1, "negative argument to SQRT", True),
    ("G0 X[LN[0]]\nM2", 1, "argument to LN", True),
    ("G0 X[ASIN[2]]\nM2", 1, "ASIN out of range", True),
    ("G0 X[ACOS[-1.5]]\nM2", 1, "ACOS out of range", True),
    ("G0 X[ATAN[1]]\nM2", 1, "ATAN needs two arguments", True),
    ("G0 X[[-8]**[1/3]]\nM2", 1, "negative number to a non-integer power", True),
    ("G0 X[EXP[1000]]\nM2", 1, "infinity", True),
    ("G0 X[10**400]\nM2", 1, "infinity", True),
    ("G0 X#<undefined>\nM2", 1, "#<undefined> is not defined", True),
    ("#<a=1\nM2", 1, "not terminated", True),
    ("G0 X#6000\nM2", 1, "out of range", True),
    ("#0=1\nM2", 1, "out of range", True),
    ("#1.5=3\nM2", 1, "parameter number must be an integer", True),
    ("#1 2\nM2", 1, "equal sign missing", True),
    ("#1=\nM2", 1, "value is missing", True),
    ("G0 X#1=2\nM2", 1, "bad character '='", True),
    ("G0 X1 X2\nM2", 1, "multiple X words", True),
    ("G1 F1 F2 X1\nM2", 1, "multiple F words", True),
    ("G0 G1 X1\nM2", 1, "two G codes from the same modal group", True),
    ("G20 G21\nM2", 1, "two G codes from the same modal group", True),
    ("M3 M4\nM2", 1, "two M codes from the same modal group", True),
    ("M7 M9\nM2", 1, "two M codes from the same modal group", True),
    ("G0 X1 (a (b) c)\nM2", 1, "nested comment", True),
    ("G0 X1\nG0 X2 (abc\nM2", 2, "unclosed comment", True),
    ("X1\nM2", 1, "without a G code that uses them", True),
    ("G80 X1\nM2", 1, "axis values with G80", True),
    ("G0 X1\nG80\nX2\nM2", 3, "without a G code that uses them", True),
    ("G4 P1 X1\nM2", 1, "without a G code that uses them", True),
    ("G1 F1 X1 P1\nM2", 1, "P word with no", True),
    ("G0 X1 Q1\nM2", 1, "Q word with no G64", True),
    ("G0 X1 R1\nM2", 1, "R word with no G2", True),
    ("G1 F10 X1 I1\nM2", 1, "I word with no G2 or G3", True),
    ("G0 X1 K1\nM2", 1, "K word with no G2 or G3", True),
    ("H1\nM2", 1, "H word with no G43", True),
    ("G43 H-1\nM2", 1, "negative H", True),
    ("G43 H1.5\nM2", 1, "H word must be an integer", True),
    ("F-1\nM2", 1, "negative F", True),
    ("S-1\nM2", 1, "negative S", True),
    ("T-1\nM2", 1, "negative T", True),
    ("G91 G53 G0 X1\nM2", 1, "cannot use G53 incremental", True),
    ("G91\nG53 G0 X1\nM2", 2, "cannot use G53 incremental", True),
    ("G53 X1\nM2", 1, "without a G code that uses them", True),
    ("F1 G53 G2 X1 I1\nM2", 1, "must use G0 or G1 with G53", True),
    ("G28 G0 X1\nM2", 1, "two G codes that both use axis values", True),
    ("G0 X1 N5\nM2", 1, "N word", True),
    ("G0 X1\n%\nM2", 2, "bad character '%'", True),
    ("%(comment)\nG0 X1\n%", 1, "bad character '%'", True),
    ("G0 X1 Y2 ?\nM2", 1, "bad character '?'", True),
    ("G0 X1 \xe9\nM2", 1, "bad character", True),
    ("G0 X[" + "[" * 2000 + "1" + "]" * 2001 + "\nM2", 1, "nested too deeply", False),
    # LinuxCNC runs these; this interpreter does not model them, so it refuses them:
    ("G41 D1\nM2", 1, "G41 (cutter radius compensation) is not supported", False),
    ("G42\nM2", 1, "G42 (cutter radius compensation) is not supported", False),
    ("G81 X0 Y0 Z-1 R1 F10\nM2", 1, "G81 (canned cycle) is not supported", False),
    ("G83 X0 Y0 Z-1 R1 Q1 F10\nM2", 1, "G83 (canned cycle) is not supported", False),
    ("G92 X1\nM2", 1, "G92 (coordinate offset) is not supported", False),
    ("G93\nM2", 1, "G93 (inverse-time feed) is not supported", False),
    ("G0 A1\nM2", 1, "A axis words are not supported", False),
    ("o100 sub\nM2", 1, "'o100 sub' has no matching 'o100 endsub'", False),
    ("M62 P1\nM2", 1, "M62 (digital output) is not supported", False),
    ("#5300=1\nM2", 1, "system parameter #5300 is not supported", False),
    ("#5420=1\nM2", 1, "system parameter #5420 is not supported", False),
    ("G0 X#5221\nM2", 1, "system parameter #5221 is not supported", False),
    ("G4 P-2\nM2", 1, "negative dwell", False),
    ("G0 X1\nG20 G0 X[10**307*9]\nM2", 2, "coordinate out of range", False),
]


@pytest.mark.parametrize("program, line, fragment, linuxcnc_rejects", ERRORS)
def test_errors_name_file_and_line(program, line, fragment, linuxcnc_rejects):
    with pytest.raises(GCodeError) as caught:
        parse_program(program, filename="bad.ngc")
    error = caught.value
    assert (error.file, error.line) == ("bad.ngc", line)
    assert str(error).startswith(f"bad.ngc:{line}: ")
    assert fragment.lower() in error.message.lower()
    assert "\n" not in str(error)


def test_tool_table_errors():
    with pytest.raises(GCodeError, match="tool 7 not found") as caught:
        run("G0 X1\nG43 H7\nM2", tool_table={1: 1.0})
    assert caught.value.line == 2


# ================================================================================ fuzzing
_ALPHABET = "GMXYZIJKRFSTPHQN0123456789.-+*/[]#<>=() ;%\tgxyzabcdeilnorstu\n"
_SEED_LINES = [
    "G1 X1.5 Y-2 F100", "G2 X10 Y0 I5 J0", "G3 X0 Y10 R10", "#1=[2*3]", "G0 X#1 Y[#1+1]",
    "#<d>=[SIN[30]+ATAN[1]/[2]]", "G20", "G21", "G91", "G90", "G43 H1", "G28", "G53 G0 Z0",
    "T1 M6", "M3 S1000", "G18 G2 X1 Z0 I0.5 K0", "(comment)", "N10 G0 X1 ; c", "G55", "G4 P1",
    "G64 P0.1", "G91.1", "G90.1", "G2 I1 P2", "G80", "%", "/G0 X2", "M2",
]


def _check_parse(text):
    try:
        program = parse_program(text, filename="fuzz.ngc", tool_table={1: 5.0, 2: 7.0})
    except GCodeError as error:
        assert error.file == "fuzz.ngc"
        assert error.line is not None and 1 <= error.line <= text.count("\n") + 1
        return
    for move in program.moves:
        assert len(move.start) == len(move.end) == 3
        assert all(math.isfinite(v) for v in move.start + move.end)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(alphabet=_ALPHABET, max_size=200))
def test_random_text_raises_only_gcode_errors(text):
    _check_parse(text)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lines=st.lists(st.sampled_from(_SEED_LINES), min_size=1, max_size=12),
       edits=st.lists(st.tuples(st.integers(0, 10_000), st.sampled_from(_ALPHABET + "\x00\xff"),
                                st.sampled_from(["insert", "delete", "replace"])), max_size=6))
def test_mutated_programs_raise_only_gcode_errors(lines, edits):
    text = list("\n".join(lines))
    for position, char, action in edits:
        index = position % (len(text) + 1)
        if action == "insert":
            text.insert(index, char)
        elif text and index < len(text):
            if action == "delete":
                del text[index]
            else:
                text[index] = char
    _check_parse("".join(text))


# ============================================================================ real programs
# (name, moves, feed moves, tools used, end); feed counts as SOURCES.md states them.
REAL_EXPECTED = {
    "3D_Chips.ngc": (4684, 4681, (1,), "M2"),
    "bear.nc": (15159, 15152, (1,), "M30"),
    "cameo.nc": (35283, 35279, (1,), "M30"),
    "wave.gcode": (1153, None, (3,), "M2"),
    "heart.ngc": (178, None, (1,), "EOF"),
    "cutout.ngc": (61, None, (2,), "EOF"),
    "3dtest.ngc": (50, None, (), "M2"),
    "arcspiral.ngc": (1005, None, (), "M2"),
    "slant_test.nc": (19, None, (3,), "EOF"),
}


@pytest.mark.parametrize("name", REAL_PROGRAMS)
def test_real_programs_parse(name):
    program = parse_program(real_program(name))
    moves, feeds, tools, end = REAL_EXPECTED[name]
    assert len(program.moves) == moves
    if feeds is not None:
        assert sum(m.kind == "feed" for m in program.moves) == feeds
    assert program.tools_used == tools and program.end == end
    assert bool(program.warnings) == (end == "EOF")
    for a, b in zip(program.moves, program.moves[1:]):
        assert a.end == b.start   # none of them changes G43 mid-way


def test_real_program_units_and_arcs():
    inch = parse_program(real_program("arcspiral.ngc"))
    arcs = [m for m in inch.moves if m.kind == "arc"]
    assert len(arcs) > 900 and all(m.plane == "XY" and m.clockwise for m in arcs)
    radii = [math.dist(m.start[:2], m.center[:2]) for m in arcs]
    assert max(radii) == pytest.approx(1.997999 * 25.4, rel=1e-6)
    planes = {m.plane for m in parse_program(real_program("3dtest.ngc")).moves if m.kind == "arc"}
    assert planes == {"XY", "XZ", "YZ"}


def test_cameo_with_its_tool_length():
    program = parse_program(real_program("cameo.nc"), tool_table={1: 10.0})
    assert [m.tool_length_offset for m in program.moves[:3]] == [0.0, 0.0, 10.0]
    zs = [m.end[2] for m in program.moves if m.kind == "feed"]
    assert min(zs) == pytest.approx(-6.0) and max(zs) <= 2.0


# ===================================================================== LinuxCNC reference
def test_canon_reader_frames_units_and_planes():
    # The reference reader itself, on a hand-written canon.txt (no rs274 needed).
    canon = """\
    1 N..... USE_LENGTH_UNITS(CANON_UNITS_MM)
    2 N..... SET_G5X_OFFSET(1, 10.0000, 0.0000, -5.0000, 0.0000, 0.0000, 0.0000)
    3 N..... SET_FEED_RATE(100.0000)
    4 N..... STRAIGHT_TRAVERSE(1.0000, 2.0000, 3.0000, 0.0000, 0.0000, 0.0000)
    5 N..... USE_LENGTH_UNITS(CANON_UNITS_INCHES)
    6 N..... SELECT_PLANE(CANON_PLANE_XZ)
    7 N..... ARC_FEED(1.0000, 2.0000, 0.5000, 1.0000, -2, 0.1000, 0.0000, 0.0000, 0.0000)
    8 N..... CHANGE_TOOL(3)
    9 N..... STRAIGHT_FEED(0.0000, 0.0000, 0.0000, 0.0000, 0.0000, 0.0000)
"""
    traverse, arc, feed = gcode_reference.parse_canon(canon)
    assert traverse.kind == "rapid" and traverse.end == pytest.approx((11.0, 2.0, -2.0))
    assert traverse.resolution == pytest.approx(1e-4) and traverse.feed == 100.0
    # XZ: first = Z, second = X, normal = Y; inches; the G5x offset stays in mm.
    assert arc.end == pytest.approx((2 * 25.4 + 10, 0.1 * 25.4, 1 * 25.4 - 5))
    assert arc.center == pytest.approx((25.4 + 10, 2.0, 0.5 * 25.4 - 5))
    assert (arc.plane, arc.rotation, arc.tool) == ("XZ", -2, 0)
    assert feed.tool == 3 and feed.end == pytest.approx((10.0, 0.0, -5.0))


@pytest.fixture(scope="module")
def rs274():
    path = gcode_reference.find_rs274()
    if path is None:
        pytest.skip("LinuxCNC's rs274 is not available (set MILLSIM_RS274)")
    return path


def assert_same_as_rs274(program, reference, g54=(0.0, 0.0, 0.0), arc_tolerance=0.01):
    """Every move's kind and end point (and arc centre and rotation) as rs274's, at 1e-6 mm beyond
    rs274's printed resolution; every arc's chords within arc_tolerance of rs274's arc."""
    assert reference.moves, "rs274 made no moves"
    assert len(program.moves) == len(reference.moves)
    offset = np.asarray(g54, dtype=np.float64)
    previous_end = None
    for move, ref in zip(program.moves, reference.moves):
        where = f"line {move.line}: {move} vs {ref}"
        limit = ref.resolution + 1e-6
        assert move.kind == ref.kind and move.tool == ref.tool, where
        assert np.abs(np.asarray(move.end) + offset - ref.end).max() <= limit, where
        if move.kind != "rapid":
            assert abs(move.feed - ref.feed) <= ref.resolution + 1e-6, where
        if move.kind == "arc":
            assert move.plane == ref.plane, where
            assert ref.rotation == (-move.turns if move.clockwise else move.turns), where
            assert np.abs(np.asarray(move.center) + offset - ref.center).max() <= limit, where
            ref_start = previous_end if previous_end is not None else np.asarray(move.start) + offset
            ref_move = type(move)(kind="arc", start=tuple(ref_start), end=ref.end, line=move.line,
                                  feed=0.0, tool=0, center=ref.center, plane=ref.plane,
                                  clockwise=ref.rotation < 0, turns=abs(ref.rotation))
            chords = linearize(move, arc_tolerance) + offset
            deviation = gcode_reference.deviation_from_arc(chords, arc_geometry(ref_move))
            assert deviation <= arc_tolerance + 4 * ref.resolution + 1e-9, where
        previous_end = np.asarray(ref.end)


@pytest.mark.parametrize("name", REAL_PROGRAMS)
def test_real_programs_match_rs274(rs274, name):
    path = real_program(name)
    reference = gcode_reference.run_rs274(path, rs274=rs274)
    program = parse_program(path)
    if program.end == "EOF":
        assert reference.error == "File ended with no percent sign or program end"
    else:
        assert reference.error is None, reference.error
    assert_same_as_rs274(program, reference)


@pytest.mark.parametrize("run_name", sorted(gcode_reference.FIXTURE_RUNS))
def test_fixtures_match_rs274(rs274, run_name):
    name, job = gcode_reference.FIXTURE_RUNS[run_name]
    reference = gcode_reference.run_rs274(DATA / name, rs274=rs274, **job)
    assert reference.error is None, reference.error
    g54 = job.get("work_offsets", {}).get("G54", (0.0, 0.0, 0.0))
    assert_same_as_rs274(parse_program(DATA / name, **job), reference, g54=g54)


@pytest.mark.parametrize("run_name", sorted(gcode_reference.FIXTURE_RUNS))
def test_fixtures_match_stored_rs274_output(run_name):
    # Golden canon.txt from rs274 (regenerate: python tests/gcode_reference.py); runs without rs274.
    name, job = gcode_reference.FIXTURE_RUNS[run_name]
    canon = (DATA / f"{run_name}.canon").read_text()
    reference = gcode_reference.RefRun(gcode_reference.parse_canon(canon), None, None, canon)
    g54 = job.get("work_offsets", {}).get("G54", (0.0, 0.0, 0.0))
    assert_same_as_rs274(parse_program(DATA / name, **job), reference, g54=g54)


def test_cameo_tool_length_matches_rs274(rs274):
    path = real_program("cameo.nc")
    job = dict(tool_table={1: 10.0}, work_offsets={"G54": (3.0, -4.0, -50.0)}, home=(0.0, 0.0, 100.0))
    reference = gcode_reference.run_rs274(path, rs274=rs274, **job)
    assert_same_as_rs274(parse_program(path, **job), reference, g54=job["work_offsets"]["G54"])


@pytest.mark.parametrize("program, line", [(p, n) for p, n, _, rejects in ERRORS if rejects])
def test_linuxcnc_rejects_the_same_line(rs274, program, line):
    reference = gcode_reference.run_rs274(program + "\n", rs274=rs274)
    assert reference.error is not None, "rs274 accepted it"
    assert reference.error_text is not None
    expected = program.split("\n")[line - 1]
    assert reference.error_text.strip() == expected.strip().encode("latin-1").decode("utf-8", "replace")
