"""O-words, predefined parameters, M98/M99 and bounded loops, each compared with LinuxCNC's rs274.

Each program below runs through `parse_program` and through rs274 (when MILLSIM_RS274 names it;
see tests/gcode_reference.py); rs274's canonical output is stored in tests/data/gcode/oword/ so
that the comparisons also run without it. Regenerate with `python tests/test_oword.py`.
"""
import time
from pathlib import Path

import pytest

import gcode_reference
from millsim.errors import GCodeError, InputError
from millsim.toolpath import parse_program
from test_gcode import assert_same_as_rs274

GOLDEN = Path(__file__).parent / "data" / "gcode" / "oword"
NCFILES = Path(__file__).resolve().parents[1] / ".ci" / "lcnc" / "usr" / "share" / "linuxcnc" / "ncfiles"

PROGRAMS = {
"sub_args_locals": """
o<square> sub
  #<size> = #1
  G1 F100 X[#<_x0> + #<size>] Y#2
  G1 Y[#2 + #<size>]
  G1 X#<_x0>
o<square> endsub
#<_x0> = 5
#<size> = 99
#1 = 7
o<square> call [2] [3]
G0 X#1 Y#<size>
M2
""",
"nested_calls_in_loops": """
o<inner> sub
  G1 F100 X[#1 * 10] Y[#2]
o<inner> endsub
o<outer> sub
  #<i> = 0
  o10 while [#<i> lt 3]
    o<inner> call [#<i>] [#1]
    #<i> = [#<i> + 1]
  o10 endwhile
o<outer> endsub
#<row> = 0
o20 repeat [2]
  o<outer> call [#<row>]
  #<row> = [#<row> + 5]
o20 endrepeat
M2
""",
"return_values": """
o<half> sub
  o1 if [#1 lt 0]
    o<half> return [0 - 1]
  o1 endif
o<half> endsub [#1 / 2]
o<none> sub
o<none> endsub
o<half> call [8]
G0 X#<_value> Y#<_value_returned>
o<half> call [-3]
G0 X#<_value> Y#<_value_returned>
o<none> call
G0 X#<_value> Y#<_value_returned>
M2
""",
"globals_vs_locals": """
o<g> sub
  #<_depth> = [#<_depth> - 1]
  #<local> = 42
  G0 X#<_depth> Y[EXISTS[#<local>]] Z[EXISTS[#<main_only>]]
o<g> endsub
#<_depth> = 0
#<main_only> = 1
#<local> = 3
o<g> call
o<g> call
G0 X#<_depth> Y#<local> Z[EXISTS[#<main_only>]]
M2
""",
"if_elseif_else": """
#1 = 0
o9 while [#1 lt 5]
  o1 if [#1 eq 0]
    G0 X1
  o1 elseif [#1 eq 1]
    G0 X2
  o1 elseif [#1 lt 4]
    o2 if [#1 eq 2]
      G0 Y2
    o2 else
      G0 Y3
    o2 endif
  o1 else
    G0 Z5
  o1 endif
  #1 = [#1 + 1]
o9 endwhile
M2
""",
"do_while_break_continue": """
#1 = 0
o1 do
  #1 = [#1 + 1]
  o2 if [#1 eq 2]
    o1 continue
  o2 endif
  o3 if [#1 gt 5]
    o1 break
  o3 endif
  G0 X#1
o1 while [#1 lt 10]
#2 = 0
o4 while [1]
  #2 = [#2 + 1]
  o5 if [#2 mod 2 eq 0]
    o4 continue
  o5 endif
  o6 if [#2 gt 7]
    o4 break
  o6 endif
  G0 Y#2
o4 endwhile
G0 Z1
M2
""",
"repeat_nested": """
#1 = 0
o1 repeat [3]
  o2 repeat [2]
    #1 = [#1 + 1]
    G1 F50 X#1
  o2 endrepeat
  G0 Y#1
o1 endrepeat
o3 repeat [0]
  G0 Z9
o3 endrepeat
o4 repeat [2.5]
  G0 Z[#1]
  #1 = [#1 + 1]
o4 endrepeat
M2
""",
"recursion": """
o<fact> sub
  o1 if [#1 le 1]
    o<fact> return [1]
  o1 endif
  o<fact> call [#1 - 1]
  G0 X[#1]
o<fact> endsub [#<_value> * #1]
o<fact> call [5]
G0 Y#<_value>
M2
""",
"numbered_labels_and_arcs": """
o100 sub
  G0 X#1 Y0
  G2 X[#1 + 10] Y0 I5 J0
o100 endsub
G0 X0 Y0
F200
o100 call [0]
o100 call [20]
o101 sub
  G3 X0 Y0 R#1
o101 endsub
o101 call [20]
M30
""",
"predefined": """
G21 G90 G0 X1 Y2 Z3
G0 X[#<_x>+1] Y[#<_y>*2] Z[#5422]
F123 S456 T3 M6
G0 X#<_feed> Y#<_rpm> Z#<_current_tool>
T4
G0 X#<_selected_tool> Y#<_coord_system> Z#5220
G55
G0 X#<_coord_system> Y#5220 Z#<_metric>
G54 G20
G0 X#<_imperial> Y#<_metric> Z#<_feed>
G0 X#5420 Y#5421 Z#<_z>
G21 G91
G0 X#<_incremental> Y#<_absolute> Z0
G90
G0 X#<_line> Y#<_motion_mode> Z#<_plane>
G18
G1 F10 X#<_plane> Y#5400 Z#<_ijk_absolute_mode>
M2
""",
"forward_call": """
o<later> call [4]
G0 Y1
M2
o<later> sub
  G0 X#1
o<later> endsub
""",
"m98_fanuc": """
O1000
G0 X0 Y0
M98 P2000 L3
M98 P2000
G0 Z5
M30
O2000
G91 G1 F100 X1
G90
M99
""",
"m98_nested": """
#1 = 7
M98 P10 L2
G0 X#1
M99
O10
#1 = [#1 + 1]
G0 Y#1
M98 P20
M99
O20
G0 Z#1
M99
""",
"labels_per_sub": """
o<a> sub
  o1 if [#1]
    G0 X1
  o1 endif
o<a> endsub
o<b> sub
  o1 if [#1]
    G0 Y1
  o1 else
    G0 Y2
  o1 endif
o<b> endsub
o<a> call [1]
o<b> call [0]
o<a> call [0]
o<b> call [1]
M2
""",
"comments_on_o_lines": """
o1 if [1] (a comment)
  G0 X1
o1 endif ; rest
O <name> sub (named with blanks)
  G0 Y#1
o<name> endsub
o<NAME> call [2] (c) [3]
N10 o2 repeat [2]
  G0 Z#2
N20 o2 endrepeat
M2
""",
"break_stale_flag": """
#1 = 0
o1 while [1]
  #1 = [#1 + 1]
  o2 if [#1 gt 2]
    o1 break
  o2 endif
o1 endwhile
#2 = 0
o3 do
  #2 = [#2 + 1]
  G0 X#2
o3 while [#2 lt 3]
M2
""",
"percent_program": """%
o1 repeat [2]
G0 X1
G0 X0
o1 endrepeat
%
G0 X5
""",
"m99_ends_main": """
G0 X1
M99
G0 X2
""",
"fewer_arguments": "#2=5\no<a> sub\nG0 X#1 Y#2 Z#3\no<a> endsub\no<a> call [1]\nG0 X#2\nM2\n",
"computed_labels": "#1=7\no#1 if [1]\nG0 X1\no7 endif\no[#1+1] repeat [2]\nG0 Y1\no8 endrepeat\nM2\n",
# a repeat left by return keeps its count, as LinuxCNC's label table does
"return_inside_repeat": ("o<a> sub\no1 repeat [3]\nG0 X#1\no2 if [#1 eq 1]\no<a> return\no2 endif\n"
                         "o1 endrepeat\no<a> endsub\no<a> call [1]\no<a> call [2]\nM2\n"),
"sub_defined_inside_if": "o1 if [1]\no<a> sub\nG0 X1\no<a> endsub\no1 endif\no<a> call\nM2\n",
"m2_inside_sub": "o<a> sub\nG0 X1\nM2\no<a> endsub\no<a> call\nG0 X5\nM2\n",
"value_set_at_definition": "o<a> sub\no<a> endsub [7]\nG0 X#<_value> Y#<_value_returned>\nM2\n",
"line_parameter": "G0 X#<_line>\n\no<a> sub\nG0 Y#<_line>\no<a> endsub\no<a> call\nM2\n",
"false_while_skips_nested_loop": "o1 while [0]\no2 while [1]\nG0 X9\no2 endwhile\no1 endwhile\nG0 X1\nM2\n",
"call_level_parameter": ("o<a> sub\nG0 X#<_call_level>\no<b> call\no<a> endsub\no<b> sub\n"
                         "G0 Y#<_call_level>\no<b> endsub\no<a> call\nM2\n"),
"line_numbers_on_o_lines": "N10 o1 repeat [2]\nN20 G0 X1\nN30 o1 endrepeat\nG0 Y1\nM2\n",
}
FILE_PROGRAMS = {
"file_sub": ("""
o<hole> call [1] [2]
o<hole> call [3] [4]
G0 X#<_value>
M2
""", {"hole.ngc": """(a subroutine file)
o<hole> sub
  G0 X#1 Y#2
  G1 F50 Z-1
  G0 Z1
  o<deeper> call [#1 + #2]
o<hole> endsub [#1 * 10]
M2
""", "deeper.ngc": """o<deeper> sub
G0 X#1
o<deeper> endsub
"""}),
}
ERROR_PROGRAMS = [
    # (name, text, line of the error, message fragment)
    ("endwhile_without_while", "G0 X1\no1 endwhile\nM2\n", 2, "'o1 endwhile' has no opening 'o1 while'"),
    ("endif_without_if", "o2 endif\nM2\n", 1, "no opening 'o2 if'"),
    ("else_of_while", "#1=0\no1 while [#1 lt 1]\n#1=1\no1 else\no1 endwhile\nM2\n", 4, "does not match 'o1 while'"),
    ("missing_sub", "o<nowhere> call\nM2\n", 1, "subroutine o<nowhere> not found"),
    ("return_outside_sub", "G0 X1\no<x> return\nM2\n", 2, "'return' outside a subroutine"),
    ("endsub_outside_sub", "o<x> endsub\nM2\n", 1, "'endsub' outside a subroutine"),
    ("unterminated_sub", "o<s> sub\nG0 X1\nM2\n", 1, "'o<s> sub' has no matching 'o<s> endsub'"),
    ("unterminated_if", "o1 if [0]\nG0 X1\nM2\n", 1, "'o1 if' has no matching 'o1 else, elseif or endif'"),
    ("unterminated_while", "o1 while [0]\nG0 X1\nM2\n", 1, "'o1 while' has no matching 'o1 endwhile'"),
    ("unterminated_repeat", "o1 repeat [0]\nM2\n", 1, "'o1 repeat' has no matching 'o1 endrepeat'"),
    ("break_outside_loop", "o1 if [1]\no1 break\no1 endif\nM2\n", 2, "does not match 'o1 if'"),
    ("duplicate_if_label", "o1 if [1]\no1 endif\no1 if [1]\no1 endif\nM2\n", 3, "duplicate O-word label o1"),
    ("nested_definition", "o<a> sub\no<b> sub\no<b> endsub\no<a> endsub\nM2\n", 2, "nested subroutine definition"),
    ("redefined_sub", "o<a> sub\no<a> endsub\no<a> sub\no<a> endsub\nM2\n", 3, "already defined"),
    ("sub_after_its_call", "o<a> call\nG0 X1\no<a> sub\no<a> endsub\nM2\n", 3, "illegal location"),
    ("too_deep", "o<r> sub\no<r> call\no<r> endsub\no<r> call\nM2\n", 2, "too many nested subroutine calls"),
    ("if_without_bracket", "o1 if 1\no1 endif\nM2\n", 1, "left bracket missing after 'if'"),
    ("while_without_bracket", "o1 while #1\no1 endwhile\nM2\n", 1, "left bracket missing after 'while'"),
    ("words_after_o_word", "o1 if [1] G0 X1\no1 endif\nM2\n", 1, "unexpected character after O-word"),
    ("unknown_o_command", "o1 frobnicate\nM2\n", 1, "unknown command in O line"),
    ("too_many_arguments", "o<a> sub\no<a> endsub\no<a> call" + " [1]" * 31 + "\nM2\n", 3, "too many subroutine arguments"),
    ("endsub_in_m98", "M98 P5\nM2\nO5\no5 endsub\n", 4, "must end with M99"),
    ("m99_in_o_sub", "o5 sub\nM99\no5 endsub\no5 call\nM2\n", 2, "M99"),
    ("m99_in_o_call", "o5 call\nM2\no5 sub\nM99\n", 4, "must end with 'O.... endsub'"),
    ("continue_in_repeat", "#1=0\no1 repeat [4]\n#1=[#1+1]\no2 if [#1 eq 2]\no1 continue\no2 endif\n"
     "G0 X#1\no1 endrepeat\nM2\n", 5, "does not match 'o1 repeat'"),
    ("m98_without_p", "M98 L2\nM2\n", 1, "needs a P word"),
    ("m98_mid_line", "G0 X1 M98 P100\nM2\n", 1, "M98 must begin its line"),
    ("read_only_parameter", "#<_x> = 1\nM2\n", 1, "read-only parameter #<_x>"),
    # LinuxCNC stores a line's parameters after reading it whole: the reading error comes first
    ("read_only_after_reading", "#<_x>=1 G0 X[1/0]\nM2\n", 1, "divide by zero"),
    ("local_not_visible", "o<a> sub\nG0 X#<m>\no<a> endsub\n#<m>=1\no<a> call\nM2\n", 2, "#<m> is not defined"),
    ("unterminated_file_sub", "o<open> call\nM2\n", None, None),  # see test_error_in_a_subroutine_file
]
ERROR_FILES = {"unterminated_file_sub": {"open.ngc": "o<open> sub\nG0 X1\n"}}


def _program(name):
    if name in PROGRAMS:
        return PROGRAMS[name].lstrip("\n"), {}
    text, files = FILE_PROGRAMS[name]
    return text.lstrip("\n"), files


def _parse(text, files, folder, **kwargs):
    for file_name, body in files.items():
        (folder / file_name).write_text(body)
    return parse_program(text, filename="t.ngc", subroutine_path=[folder], **kwargs)


@pytest.fixture(scope="module")
def rs274():
    path = gcode_reference.find_rs274()
    if path is None:
        pytest.skip("LinuxCNC's rs274 is not available (set MILLSIM_RS274)")
    return path


ALL_PROGRAMS = sorted(PROGRAMS) + sorted(FILE_PROGRAMS)


@pytest.mark.parametrize("name", ALL_PROGRAMS)
def test_program_matches_rs274(rs274, name, tmp_path):
    text, files = _program(name)
    reference = gcode_reference.run_rs274(text, rs274=rs274, files=files)
    assert reference.error is None, reference.error
    assert_same_as_rs274(_parse(text, files, tmp_path), reference)


@pytest.mark.parametrize("name", ALL_PROGRAMS)
def test_program_matches_stored_rs274_output(name, tmp_path):
    text, files = _program(name)
    canon = (GOLDEN / f"{name}.canon").read_text()
    reference = gcode_reference.RefRun(gcode_reference.parse_canon(canon), None, None, canon)
    assert_same_as_rs274(_parse(text, files, tmp_path), reference)


@pytest.mark.parametrize("name, text, line, fragment", [e for e in ERROR_PROGRAMS if e[2] is not None])
def test_errors_name_file_and_line(name, text, line, fragment, tmp_path):
    with pytest.raises(GCodeError) as caught:
        _parse(text, ERROR_FILES.get(name, {}), tmp_path)
    error = caught.value
    assert (error.file, error.line) == ("t.ngc", line), str(error)
    assert fragment is None or fragment.lower() in error.message.lower(), str(error)
    assert "\n" not in str(error)


@pytest.mark.parametrize("name, text, line, fragment", ERROR_PROGRAMS)
def test_linuxcnc_rejects_the_same_programs(rs274, name, text, line, fragment):
    reference = gcode_reference.run_rs274(text, rs274=rs274, files=ERROR_FILES.get(name, {}))
    assert reference.error is not None, "rs274 accepted it"
    if line is not None and name not in _REJECTED_AT_THE_END:
        assert reference.error_text.strip() == text.split("\n")[line - 1].strip()


# rs274 notices these only at the end of the file (and names its last line); millsim names the
# line that opened what was never closed.
_REJECTED_AT_THE_END = {"missing_sub", "unterminated_sub", "unterminated_if", "unterminated_while",
                        "unterminated_repeat"}


def test_error_in_a_subroutine_file_names_that_file(tmp_path):
    (tmp_path / "bad.ngc").write_text("o<bad> sub\nG0 X1\nG1 X2\no<bad> endsub\n")
    with pytest.raises(GCodeError) as caught:
        parse_program("o<bad> call\nM2\n", filename="t.ngc", subroutine_path=[tmp_path])
    assert caught.value.file == str(tmp_path / "bad.ngc") and caught.value.line == 3
    assert "zero feed rate" in caught.value.message
    (tmp_path / "open.ngc").write_text("o<open> sub\nG0 X1\n")
    with pytest.raises(GCodeError, match="ended inside subroutine o<open>") as caught:
        parse_program("o<open> call\nM2\n", filename="t.ngc", subroutine_path=[tmp_path])
    assert caught.value.file == str(tmp_path / "open.ngc")
    (tmp_path / "other.ngc").write_text("o<something> sub\no<something> endsub\n")
    with pytest.raises(GCodeError, match=r"other.ngc has no 'o<other> sub'") as caught:
        parse_program("G0 X1\no<other> call\nM2\n", filename="t.ngc", subroutine_path=[tmp_path])
    assert (caught.value.file, caught.value.line) == ("t.ngc", 2)


def test_moves_name_their_file_and_line(tmp_path):
    text, files = _program("file_sub")
    program = _parse(text, files, tmp_path)
    hole = str(tmp_path / "hole.ngc")
    assert [(m.file, m.line) for m in program.moves[:4]] == [(hole, 3), (hole, 4), (hole, 5),
                                                              (str(tmp_path / "deeper.ngc"), 2)]
    assert program.moves[-1].file is None and program.moves[-1].line == 3
    # A subroutine defined in the main program: its moves name its own lines.
    program = parse_program(PROGRAMS["sub_args_locals"].lstrip("\n"))
    assert [m.line for m in program.moves] == [3, 4, 5, 11]


def test_subroutine_search_order(tmp_path):
    first, second, own = tmp_path / "a", tmp_path / "b", tmp_path / "prog"
    for folder, x in ((first, 1), (second, 2), (own, 3)):
        folder.mkdir()
        (folder / "s.ngc").write_text(f"o<s> sub\nG0 X{x}\no<s> endsub\n")
    (own / "p.ngc").write_text("o<s> call\nM2\n")
    ends = lambda **kw: [m.end for m in parse_program(own / "p.ngc", **kw).moves]  # noqa: E731
    assert ends(subroutine_path=[first, second]) == [(1, 0, 0)]
    assert ends(subroutine_path=[second]) == [(2, 0, 0)]
    assert ends() == [(3, 0, 0)]          # the program's own folder comes last
    with pytest.raises(GCodeError, match="subroutine o<s> not found"):
        parse_program("o<s> call\nM2\n")  # text has no folder of its own


def test_unbounded_loop_stops_with_one_line_error():
    with pytest.raises(GCodeError) as caught:
        parse_program("G0 X1\no1 while [1]\nG0 X2\no1 endwhile\nM2\n", filename="loop.ngc",
                      max_iterations=1000)
    error = caught.value
    assert error.file == "loop.ngc" and error.line in (2, 3, 4)
    assert "1,000 executed lines" in error.message and "max_iterations" in error.message
    assert "\n" not in str(error)
    # M99 loops forever in LinuxCNC only with loop_on_main_m99; a counted loop stays within bounds.
    assert len(parse_program("o1 repeat [300]\nG0 X1\no1 endrepeat\nM2\n", max_iterations=1000).moves) == 300
    for bad in (0, -1, 1.5, True, "10"):
        with pytest.raises(InputError):
            parse_program("M2\n", max_iterations=bad)


def test_a_million_executed_lines_run_in_reasonable_time():
    text = "#1=0\no1 while [#1 lt 333333]\n#1=[#1+1]\no1 endwhile\nM2\n"
    start = time.perf_counter()
    parse_program(text)
    assert time.perf_counter() - start < 30.0   # the benchmark's figure is ~3 s on an idle core


def test_compiled_lines_give_the_reader_s_values_and_errors():
    # Lines run more than once are compiled; the values, order of evaluation and errors are the
    # reader's: #<a> exists once its assignment is read; #2 reads the old #1; the error comes on
    # the run that divides by zero.
    text = "#1=3\no1 repeat [3]\n#<a>=[#<a>+1] #2=#1 #1=[#1-1] G0 X[6/#1] Y#2 Z#<a>\no1 endrepeat\nM2\n"
    assert [m.end for m in parse_program("#<a>=0\n" + text).moves] == [(2, 0, 0), (3, 3, 1), (6, 2, 2)]
    with pytest.raises(GCodeError, match="divide by zero") as caught:
        parse_program("#1=2\no1 repeat [3]\n#1=[#1-1] G0 X[1/#1]\no1 endrepeat\nM2\n", filename="t.ngc")
    assert caught.value.line == 3
    with pytest.raises(GCodeError, match="bad number format") as caught:
        parse_program("o1 repeat [2]\nG0 X1.2.3\no1 endrepeat\nM2\n", filename="t.ngc")


def regenerate_golden() -> None:
    """Rewrite tests/data/gcode/oword/*.canon from rs274."""
    rs274 = gcode_reference.find_rs274()
    if rs274 is None:
        raise SystemExit("rs274 is not available: set MILLSIM_RS274")
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name in ALL_PROGRAMS:
        text, files = _program(name)
        run = gcode_reference.run_rs274(text, rs274=rs274, files=files)
        if run.error:
            raise SystemExit(f"{name}: rs274 failed: {run.error} ({run.error_text})")
        (GOLDEN / f"{name}.canon").write_text(run.canon)
        print(f"{name}.canon: {len(run.moves)} moves")


if __name__ == "__main__":
    regenerate_golden()


# ======================================================= LinuxCNC's example programs (ncfiles)
# Left out: programs for lathes, plasma cutters, probing, and rotary axes (millsim mills in X, Y, Z).
NCFILES_LEFT_OUT = {
    "lathe-g76.ngc", "lathe_g70_71_demo.ngc", "lathe_g7x_face_boring.ngc", "lathe_g7x_quadrants.ngc",
    "lathe_pawn.ngc", "lathecomp.ngc", "g76.ngc", "threading.ngc",          # lathe
    "plasmatest.ngc", "touchoff.ngc", "x-trim.ngc",                         # plasma
    "gridprobe.ngc", "probe-hole.ngc", "smartprobe.ngc", "tool-length-probe.ngc",  # probing
    "b-index.ngc", "cone.ngc", "daisy.ngc",                                 # A, B axes
}
# Milling programs rs274 runs that still fail here, for features other parts of issue 28 add.
NCFILES_EXPECTED_FAILURES = {
    "comp-g1.ngc": "cutter radius compensation (G41/G42)",
    "comp.ngc": "cutter radius compensation (G41/G42)",
    "comp311.ngc": "cutter radius compensation (G41/G42)",
    "comp311_2.ngc": "cutter radius compensation (G41/G42)",
    "gmoccapy_2_tools_with_cutter_radius_compensation.ngc": "cutter radius compensation (G41/G42)",
    "useful-subroutines.ngc": "cutter radius compensation (G41/G42)",
    "hole-circle.ngc": "canned cycles (G81)",
    "mmount.ngc": "canned cycles (G81)",
    "polar.ngc": "canned cycles (G81)",
    "m70m72-demo.ngc": "modal state (M70-M73)",
    "m73-demo.ngc": "modal state (M70-M73)",
    "toplevel.ngc": "modal state (M70-M73)",
    "systems.ngc": "coordinate offsets (G92, G10)",
    "offsets.ngc": "tool and offset data (M61, G10)",
    "spiral.ngc": "polar coordinates (@, ^)",
}


def _ncfiles():
    if not NCFILES.is_dir():
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"{NCFILES} is not available"))]
    params = []
    for path in sorted(NCFILES.glob("*.ngc")):
        if path.name in NCFILES_LEFT_OUT:
            continue
        marks = ()
        if path.name in NCFILES_EXPECTED_FAILURES:
            marks = pytest.mark.xfail(reason=NCFILES_EXPECTED_FAILURES[path.name], raises=GCodeError,
                                      strict=True)
        params.append(pytest.param(path.name, marks=marks))
    return params


@pytest.mark.parametrize("name", _ncfiles())
def test_linuxcnc_example_programs(rs274, name):
    path = NCFILES / name
    reference = gcode_reference.run_rs274(path, rs274=rs274)
    if reference.error is not None:
        pytest.skip(f"rs274 rejects it too: {reference.error}")
    program = parse_program(path)
    if not reference.moves:   # programs that only compute and print (factorial.ngc, retval.ngc, ...)
        assert program.moves == []
    else:
        assert_same_as_rs274(program, reference)
    assert ("PROGRAM_END()" in reference.canon) == (program.end in ("M2", "M30", "M99"))


# =========================================================== random O-word programs against rs274
_RANDOM_LINES = [
    "o1 if [#1 lt 3]", "o1 elseif [#2]", "o1 else", "o1 endif", "o2 while [#1 lt 4]", "o2 endwhile",
    "o2 break", "o2 continue", "o3 do", "o3 while [#1 lt 5]", "o4 repeat [2]", "o4 endrepeat",
    "#1=[#1+1]", "#2=[#2+1]", "G0 X#1 Y#2", "G1 F10 X[#1*2]", "o<s> call [#1]", "o<s> sub",
    "o<s> endsub [#1]", "o<s> return", "G0 Z#<_value>", "M98 P7", "M99", "O7", "#<a>=#1", "G0 X#<a>",
    "o5 if [1]", "o5 endif", "o<t> sub", "o<t> endsub", "o<t> call", "M2",
]


def _random_programs(count, seed):
    import random
    rng = random.Random(seed)
    return ["\n".join(rng.choice(_RANDOM_LINES) for _ in range(rng.randint(2, 12))) + "\nM2\n"
            for _ in range(count)]


def _outcome(text):
    """(moves' ends rounded, error line or None); None when the program loops (max_iterations)."""
    try:
        program = parse_program(text, filename="t.ngc", max_iterations=20_000)
    except GCodeError as error:
        if "max_iterations" in error.message:
            return None
        assert error.file == "t.ngc" and error.line is not None and "\n" not in str(error)
        return None, error
    return [tuple(round(v, 4) for v in m.end) for m in program.moves], None


def test_random_o_word_programs_raise_only_gcode_errors():
    for text in _random_programs(400, 7):
        _outcome(text)


def test_random_o_word_programs_match_rs274(rs274):
    import subprocess
    compared = 0
    for text in _random_programs(120, 28):
        ours = _outcome(text)
        if ours is None:
            continue
        try:
            reference = gcode_reference.run_rs274(text, rs274=rs274, timeout=5)
        except subprocess.TimeoutExpired:   # rs274 loops forever where millsim stopped it
            continue
        moves, error = ours
        assert (error is None) == (reference.error is None), (text, error, reference.error)
        if error is None:
            assert moves == [tuple(round(v, 4) for v in m.end) for m in reference.moves], text
        elif not any(word in error.message for word in ("before the end", "not found", "ended inside")):
            assert reference.error_text.strip() == text.split("\n")[error.line - 1].strip(), (text, error)
        compared += 1
    assert compared > 80
