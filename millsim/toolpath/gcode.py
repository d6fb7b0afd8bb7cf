"""G-code interpreter for LinuxCNC's dialect: program text in, canonical moves in millimetres out.

The reading and the order of execution follow LinuxCNC's `rs274ngc` interpreter (`interp_read.cc`,
`interp_check.cc`, `interp_execute.cc`, `interp_convert.cc`), which decides every doubt:

* a line is normalised first: blanks (space, tab, CR) outside comments removed, A-Z lower-cased,
  so `G 0 1 X 1 . 5` is `g01x1.5`; `( )` comments may not nest; `;` comments to the end of line;
* a line is read completely (all parameter reads see the values from before the line), checked,
  its parameter assignments applied, then executed in LinuxCNC's order: F, S, T, M6, M3/M4/M5,
  M7/M8/M9, G4, plane, units, G40, G43/G49, G54..G59.3, G61/G64, G90/G91, G90.1/G91.1, G98/G99,
  G28/G53, motion, then M0/M1/M2/M30. So `F` on a `G20` line is in the *previous* units, while
  the axis words are in the new ones;
* anything this interpreter does not model raises `GCodeError` with the file and the 1-based line:
  cutter compensation (G41/G42), canned cycles (G73-G89), G5 splines, G10, G30, G33, G38, G52,
  G92, G93/G95/G96, G7, M19, M48-M53, M60-M73, user M codes, axes A B C U V W and LinuxCNC's
  system parameters (#5001 and up) other than the readable #5220, #5400, #5420-#5428 (and #5599,
  which may be set). A file ending without M2/M30 (or its closing `%`) is accepted with a
  warning, since CAMotics programs often do (LinuxCNC calls it an error).

O-words and M98/M99 (LinuxCNC's interp_o_word.cc is the model): a program is read once into
blocks (`_Source`: every line normalised and classified, O-word lines with their label and keyword
read), and an executor with a call stack runs them. Control flow is a jump between line indices,
never a re-read of the text, but it follows LinuxCNC's own model step by step, because its corner
cases are the dialect: a false `if`, a `while` that ends, a `break` or a call to a subroutine not
yet defined *skip forward* to the next line naming the same label (only O-word lines are looked
at); labels seen are kept in a table (LinuxCNC's offset_map) that loops and calls jump back to;
loop and `if` labels are local to the subroutine (`name#label`), subroutine labels global. Each
call level (`_Frame`) has its named locals and the saved #1-#30; `#<_name>` parameters are global.
A subroutine not found in the program is read from `name.ngc` in the subroutine path, then in the
program's folder. Each move and error keeps the file and line it came from. A line executed more
than once is compiled into closures (`_compile_block`, `expressions.compile_*`) that evaluate what
the reader evaluates, so that a loop of a million executed lines takes seconds, not minutes;
the executed lines are counted against `max_iterations`.

Coordinates and the tool-length offset (the choice this module makes, documented once here):
every `Move.start` / `Move.end` is the position of LinuxCNC's *controlled point* expressed in the
G54 work frame, in mm: programmed work coordinates in the active G54..G59.3 system, moved into the
G54 frame. This is exactly what LinuxCNC's canonical interface reports (rs274's `STRAIGHT_FEED`
etc.), and it is the tool-tip position whenever the active tool-length offset (G43) is the loaded
tool's length, or when a program uses no length offsets and is written in tool-tip coordinates (as
CAM output for CAMotics is). G43 changes where the machine goes: machine Z = work Z + work offset +
tool-length offset, so G53 (machine coordinates) and G28 (a machine home) land at the machine
position minus the offset, i.e. at the tool tip. Switching G43/G49 mid-program shifts the controlled
point without moving the machine, so the next move starts where the tip now is: `Move.start` is
always where that move really starts, and may differ from the previous `Move.end` by the change of
offset. `Move.tool_length_offset` carries the offset in effect for callers that model it otherwise.
By default the program starts at machine zero, as LinuxCNC does: (0, 0, 0) without work offsets.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Literal, Mapping, Sequence

from millsim.errors import GCodeError, InputError
from millsim.toolpath import arcs
from millsim.toolpath.expressions import (
    Parameters,
    as_integer,
    compile_expression,
    compile_integer_value,
    compile_parameter_setting,
    compile_real_value,
    read_expression,
    read_integer_value,
    read_parameter_setting,
    read_real_value,
)

__all__ = ["Move", "ToolChange", "Program", "parse_program", "normalize_line", "COORDINATE_SYSTEMS"]

MM_PER_INCH = 25.4
Vec3 = tuple[float, float, float]
MoveKind = Literal["rapid", "feed", "arc"]
Plane = Literal["XY", "XZ", "YZ"]

#: The work coordinate systems, in LinuxCNC's order (#5220 = 1 ... 9).
COORDINATE_SYSTEMS = ("G54", "G55", "G56", "G57", "G58", "G59", "G59.1", "G59.2", "G59.3")


@dataclass(frozen=True, slots=True)
class Move:
    """One canonical move. Lengths in mm, positions in the G54 work frame (see the module notes).

    kind : "rapid" (G0, G28), "feed" (G1) or "arc" (G2/G3)
    start, end : (3,) float positions of the controlled point (x, y, z)
    line : 1-based line of the program that made the move
    feed : programmed feed rate in effect, mm/min (also carried on rapids, which ignore it)
    tool : tool in the spindle (changed by M6; 0 = none)
    selected_tool : last tool selected with T (what the next M6 loads)
    spindle : "cw" (M3), "ccw" (M4) or "off" (M5)
    spindle_speed : S, rev/min
    tool_length_offset : active G43 offset, mm (0 under G49)
    center : arcs only, (3,) centre; its normal-axis coordinate is the start's
    plane : arcs only, "XY" (G17), "XZ" (G18) or "YZ" (G19); see `arcs.PLANE_AXES`
    clockwise : arcs only, True for G2 (negative rotation about the plane's normal)
    turns : arcs only, P word: 1 = up to one revolution, each more adds a full turn
    """

    kind: MoveKind
    start: Vec3
    end: Vec3
    line: int
    feed: float
    tool: int
    selected_tool: int = 0
    spindle: str = "off"
    spindle_speed: float = 0.0
    tool_length_offset: float = 0.0
    center: Vec3 | None = None
    plane: Plane | None = None
    clockwise: bool | None = None
    turns: int = 1
    file: str | None = None

    @property
    def effective_tool(self) -> int:
        """The tool to simulate: the spindle's tool, else the selected one.

        LinuxCNC only loads a tool on M6; programs written for CAMotics often select with `T`
        alone (heart.ngc: `T1`), which LinuxCNC would run with whatever tool is in the spindle.
        """
        return self.tool if self.tool else self.selected_tool


@dataclass(frozen=True, slots=True)
class ToolChange:
    """An M6: `tool` is loaded at `line` (of `file`, None for the main program); `move_index` is the
    index of the first move made with it."""

    line: int
    tool: int
    move_index: int
    file: str | None = None


@dataclass(frozen=True)
class Program:
    """The interpreted program.

    moves : every canonical move, in order
    tool_changes : every M6
    tools_used : distinct `Move.effective_tool` values of the moves (tool 0 left out), in order of use
    end : what ended the program: "M2", "M30", "M99" (in the main program), "%" (closing percent
        line) or "EOF"
    end_line : 1-based line of the end (for "EOF" the number of lines)
    end_file : the file of `end_line` when the program ended in a subroutine file, else None
    warnings : (line, message) of things LinuxCNC would reject but that lose nothing (a file
        that ends without M2/M30 or without its closing `%`: the last line, 0 for an empty file)
    """

    filename: str
    moves: list[Move]
    tool_changes: list[ToolChange]
    tools_used: tuple[int, ...]
    end: str
    end_line: int
    warnings: list[tuple[int, str]] = field(default_factory=list)
    end_file: str | None = None


# ---------------------------------------------------------------------------------------------
# line normalisation (LinuxCNC's close_and_downcase)
# ---------------------------------------------------------------------------------------------
_STRIP_AND_LOWER = {ord(" "): None, ord("\t"): None, ord("\r"): None,
                    **{ord(c): ord(c.lower()) for c in "ABCDEFGHIJKLMNOPQRSTUVWXYZ"}}


def normalize_line(raw: str) -> str:
    """Remove blanks outside comments and lower-case A-Z outside comments; comments stay in place.

    Raises GCodeError (without a line number) for a nested or an unclosed `(` comment.
    """
    if "(" not in raw and ";" not in raw:
        return raw.translate(_STRIP_AND_LOWER)
    out: list[str] = []
    in_comment = False
    for i, ch in enumerate(raw):
        if in_comment:
            out.append(ch)
            if ch == ")":
                in_comment = False
            elif ch == "(":
                raise GCodeError("nested comment found")
        elif ch == ";":
            out.append(raw[i:])
            break
        elif ch == "(":
            in_comment = True
            out.append(ch)
        else:
            out.append(ch.translate(_STRIP_AND_LOWER))
    if in_comment:
        raise GCodeError("unclosed comment found")
    return "".join(out)


# ---------------------------------------------------------------------------------------------
# reading a line into a block (LinuxCNC's read_items)
# ---------------------------------------------------------------------------------------------
# G codes (x10) -> modal group, for the codes this interpreter executes.
_G_GROUPS = {
    40: 0, 280: 0, 530: 0,
    0: 1, 10: 1, 20: 1, 30: 1, 800: 1,
    170: 2, 180: 2, 190: 2,
    900: 3, 910: 3,
    901: 4, 911: 4,
    940: 5,
    200: 6, 210: 6,
    400: 7,
    430: 8, 490: 8,
    980: 10, 990: 10,
    540: 12, 550: 12, 560: 12, 570: 12, 580: 12, 590: 12, 591: 12, 592: 12, 593: 12,
    610: 13, 611: 13, 640: 13,
    970: 14,
    80: 15,  # G8, lathe radius mode: LinuxCNC's default, no effect on a mill
}
# G codes LinuxCNC knows but this interpreter does not model.
_G_UNSUPPORTED = {
    50: "G5 (cubic spline)", 51: "G5.1 (quadratic spline)", 52: "G5.2 (NURBS)", 53: "G5.3 (NURBS)",
    70: "G7 (lathe diameter mode)", 100: "G10 (set offsets/tool data)",
    171: "G17.1", 181: "G18.1", 191: "G19.1",
    281: "G28.1 (store home)", 300: "G30 (go to second home)", 301: "G30.1",
    330: "G33 (spindle-synchronised motion)", 331: "G33.1 (rigid tapping)",
    382: "G38.2 (probing)", 383: "G38.3 (probing)", 384: "G38.4 (probing)", 385: "G38.5 (probing)",
    410: "G41 (cutter radius compensation)", 411: "G41.1 (cutter radius compensation)",
    420: "G42 (cutter radius compensation)", 421: "G42.1 (cutter radius compensation)",
    431: "G43.1 (dynamic tool length offset)", 432: "G43.2 (additional tool length offset)",
    520: "G52 (local coordinate offset)",
    700: "G70 (lathe finishing cycle)", 710: "G71 (lathe roughing cycle)", 711: "G71.1", 712: "G71.2",
    720: "G72 (lathe roughing cycle)", 721: "G72.1", 722: "G72.2",
    730: "G73 (canned cycle)", 740: "G74 (canned cycle)", 760: "G76 (threading cycle)",
    810: "G81 (canned cycle)", 820: "G82 (canned cycle)", 830: "G83 (canned cycle)",
    840: "G84 (canned cycle)", 850: "G85 (canned cycle)", 860: "G86 (canned cycle)",
    870: "G87 (canned cycle)", 880: "G88 (canned cycle)", 890: "G89 (canned cycle)",
    920: "G92 (coordinate offset)", 921: "G92.1", 922: "G92.2", 923: "G92.3",
    930: "G93 (inverse-time feed)", 950: "G95 (feed per revolution)",
    960: "G96 (constant surface speed)",
}
# M codes -> modal group, for the codes this interpreter executes.
_M_GROUPS = {0: 4, 1: 4, 2: 4, 30: 4, 99: 4, 6: 6, 3: 7, 4: 7, 5: 7, 7: 8, 8: 8, 9: 8}
_M_UNSUPPORTED = {
    19: "M19 (spindle orient)", 48: "M48 (override enable)", 49: "M49 (override disable)",
    50: "M50 (feed override control)", 51: "M51 (spindle override control)",
    52: "M52 (adaptive feed)", 53: "M53 (feed stop control)", 60: "M60 (pallet change)",
    61: "M61 (set current tool)", 62: "M62 (digital output)", 63: "M63 (digital output)",
    64: "M64 (digital output)", 65: "M65 (digital output)", 66: "M66 (wait on input)",
    67: "M67 (analog output)", 68: "M68 (analog output)", 70: "M70 (save modal state)",
    71: "M71 (invalidate modal state)", 72: "M72 (restore modal state)",
    73: "M73 (save/autorestore modal state)",
}
_REAL_WORDS = frozenset("xyzijkrfspq")
_AXIS_WORDS = ("x", "y", "z")
_UNSUPPORTED_AXES = frozenset("abcuvw")


# LinuxCNC reads G codes to a tenth, allowing this much slack (read_g), and P of an arc to 0.001.
_G_CODE_SLACK = 0.001
_ARC_P_SLACK = 0.001


def _g_name(code10: int) -> str:
    return f"G{code10 // 10}" if code10 % 10 == 0 else f"G{code10 // 10}.{code10 % 10}"


class _Block:
    """What one line says: G codes by modal group (x10), M codes by group, and the other words."""

    __slots__ = ("g", "m", "words")

    def __init__(self) -> None:
        self.g: dict[int, int] = {}
        self.m: dict[int, int] = {}
        self.words: dict[str, float] = {}


def _read_block(line: str, params: Parameters) -> _Block:
    block = _Block()
    pos = 0
    length = len(line)
    if line.startswith("/"):
        pos = 1
    if line.startswith("n", pos):
        pos = _skip_line_number(line, pos + 1)
    while pos < length:
        c = line[pos]
        if c == "(":
            pos = line.index(")", pos) + 1
        elif c == ";":
            break
        elif c == "#":
            pos = read_parameter_setting(line, pos, params)
        elif c == "g":
            value, pos = read_real_value(line, pos + 1, params)
            _add_g(block, value)
        elif c == "m":
            code, pos = read_integer_value(line, pos + 1, params, "M code")
            _add_m(block, code)
        elif c in _REAL_WORDS:
            value, pos = read_real_value(line, pos + 1, params)
            _add_word(block, c, value)
        elif c == "h" or c == "t":
            value, pos = read_real_value(line, pos + 1, params)
            _add_word(block, c, value)
        elif c in _UNSUPPORTED_AXES:
            raise GCodeError(f"{c.upper()} axis words are not supported (only X, Y and Z)")
        elif c == "n":
            raise GCodeError("an N word (line number) may only start a line")
        elif c in "delo$@^":
            raise GCodeError(f"{c.upper()} words are not supported")
        else:
            raise GCodeError(f"bad character {c!r} used")
    return block


def _compile_block(line: str) -> tuple:
    """`_read_block` compiled: steps `(kind, function)` that build the same block when run.

    kind 0: a parameter setting; 1: a G code; 2: an M code; else the word's letter. Raises
    GCodeError (or RecursionError) where `_read_block` would fail on every run."""
    steps = []
    pos = 0
    length = len(line)
    if line.startswith("/"):
        pos = 1
    if line.startswith("n", pos):
        pos = _skip_line_number(line, pos + 1)
    while pos < length:
        c = line[pos]
        if c == "(":
            pos = line.index(")", pos) + 1
        elif c == ";":
            break
        elif c == "#":
            step, pos = compile_parameter_setting(line, pos)
            steps.append((0, step))
        elif c == "g":
            fn, pos = compile_real_value(line, pos + 1)
            steps.append((1, fn))
        elif c == "m":
            fn, pos = compile_integer_value(line, pos + 1, "M code")
            steps.append((2, fn))
        elif c in _REAL_WORDS or c == "h" or c == "t":
            fn, pos = compile_real_value(line, pos + 1)
            steps.append((c, fn))
        else:
            raise GCodeError(f"bad character {c!r} used")  # _read_block names it on the run
    return tuple(steps)


def _run_compiled(steps: tuple, params: Parameters) -> _Block:
    block = _Block()
    for kind, fn in steps:
        if kind == 0:
            fn(params)
        elif kind == 1:
            _add_g(block, fn(params))
        elif kind == 2:
            _add_m(block, fn(params))
        else:
            _add_word(block, kind, fn(params))
    return block


def _skip_line_number(line: str, pos: int) -> int:
    start = pos
    while pos < len(line) and line[pos].isdigit():
        pos += 1
    if pos == start:
        raise GCodeError("bad format of line number: N needs digits")
    if line.startswith(".", pos):  # LinuxCNC accepts and ignores fractional line numbers
        pos += 1
        start = pos
        while pos < len(line) and line[pos].isdigit():
            pos += 1
        if pos == start:
            raise GCodeError("bad format of line number: digits expected after '.'")
    return pos


def _add_g(block: _Block, value: float) -> None:
    scaled = 10.0 * value
    code = math.floor(scaled)
    if scaled - code > 1.0 - _G_CODE_SLACK:
        code = math.ceil(scaled)
    elif scaled - code > _G_CODE_SLACK:
        raise GCodeError(f"unknown G code G{value:g}")
    if code < 0:
        raise GCodeError(f"negative G code G{value:g}")
    if code in _G_UNSUPPORTED:
        raise GCodeError(f"{_G_UNSUPPORTED[code]} is not supported")
    group = _G_GROUPS.get(code)
    if group is None:
        raise GCodeError(f"unknown G code {_g_name(code)}")
    previous = block.g.get(group)
    if previous is not None:
        if code == 800:  # LinuxCNC lets G80 share a line with another motion code
            return
        if previous != 800:
            raise GCodeError(f"two G codes from the same modal group: {_g_name(previous)} and {_g_name(code)}")
    block.g[group] = code


def _add_m(block: _Block, code: int) -> None:
    if code < 0:
        raise GCodeError(f"negative M code M{code}")
    if code == 98:  # LinuxCNC reads M98 only at the start of a line (read_items)
        raise GCodeError("M98 must begin its line (M98 P... L...)")
    if code in _M_UNSUPPORTED:
        raise GCodeError(f"{_M_UNSUPPORTED[code]} is not supported")
    if 100 <= code <= 199:
        raise GCodeError(f"user-defined M code M{code} is not supported")
    group = _M_GROUPS.get(code)
    if group is None:
        raise GCodeError(f"unknown M code M{code}")
    if group in block.m:
        raise GCodeError(f"two M codes from the same modal group: M{block.m[group]} and M{code}")
    block.m[group] = code


def _add_word(block: _Block, letter: str, value: float) -> None:
    if letter in block.words:
        raise GCodeError(f"multiple {letter.upper()} words on one line")
    if letter in "fs" and value < 0.0:
        raise GCodeError(f"negative {letter.upper()} word: {value:g}")
    if letter in "ht":
        value = as_integer(value, f"{letter.upper()} word")
        if value < 0:
            raise GCodeError(f"negative {letter.upper()} word: {value}")
    block.words[letter] = value


# ---------------------------------------------------------------------------------------------
# reading a file into blocks
# ---------------------------------------------------------------------------------------------
# Line kinds. A program is read once: every line normalised and classified; O-word lines (and
# lines starting with M98/M99) also have their label and keyword read, so that running them is a
# lookup and control flow is a jump between line indices.
_BLANK, _PLAIN, _CONTROL, _PERCENT, _ERROR = range(5)

# O-word types (LinuxCNC's o_ops order).
(_O_NONE, _O_SUB, _O_ENDSUB, _O_CALL, _O_DO, _O_WHILE, _O_IF, _O_ELSEIF, _O_ELSE, _O_ENDIF, _O_BREAK,
 _O_CONTINUE, _O_ENDWHILE, _O_RETURN, _O_REPEAT, _O_ENDREPEAT, _M98, _M99, _O_BARE) = range(19)
_O_NAMES = {_O_NONE: "?", _O_SUB: "sub", _O_ENDSUB: "endsub", _O_CALL: "call", _O_DO: "do",
            _O_WHILE: "while", _O_IF: "if", _O_ELSEIF: "elseif", _O_ELSE: "else", _O_ENDIF: "endif",
            _O_BREAK: "break", _O_CONTINUE: "continue", _O_ENDWHILE: "endwhile", _O_RETURN: "return",
            _O_REPEAT: "repeat", _O_ENDREPEAT: "endrepeat", _M98: "M98", _M99: "M99", _O_BARE: ""}
# LinuxCNC tries the keywords in this order (read_o).
_O_KEYWORDS = (("sub", _O_SUB), ("endsub", _O_ENDSUB), ("call", _O_CALL), ("do", _O_DO),
               ("while", _O_WHILE), ("repeat", _O_REPEAT), ("if", _O_IF), ("elseif", _O_ELSEIF),
               ("else", _O_ELSE), ("endif", _O_ENDIF), ("break", _O_BREAK), ("continue", _O_CONTINUE),
               ("endwhile", _O_ENDWHILE), ("endrepeat", _O_ENDREPEAT), ("return", _O_RETURN))
# Labels of these are global; the others (loops, conditionals) are local to the subroutine.
_GLOBAL_O = frozenset((_O_SUB, _O_BARE, _O_ENDSUB, _O_CALL, _M98, _O_RETURN, _M99))
_TESTED_O = frozenset((_O_WHILE, _O_REPEAT, _O_IF, _O_ELSEIF))
_OPENERS = {_O_ELSEIF: "if", _O_ELSE: "if", _O_ENDIF: "if", _O_BREAK: "while", _O_CONTINUE: "while",
            _O_ENDWHILE: "while", _O_ENDREPEAT: "repeat"}
_OPENER_TYPES = {_O_ELSEIF: (_O_IF,), _O_ELSE: (_O_IF,), _O_ENDIF: (_O_IF,),
                 _O_BREAK: (_O_WHILE, _O_DO), _O_CONTINUE: (_O_WHILE, _O_DO),
                 _O_ENDWHILE: (_O_WHILE,), _O_ENDREPEAT: (_O_REPEAT,)}
_O_NUMBER = re.compile(r"[0-9]+(?![0-9.#\[])")
# LinuxCNC's INTERP_SUB_PARAMS and INTERP_SUB_ROUTINE_LEVELS.
_SUB_PARAMETERS = 30
_SUB_LEVELS = 10
# Call types of a frame (LinuxCNC's CT_NONE, CT_NGC_OWORD_SUB, CT_NGC_M98_SUB).
_CT_NONE, _CT_OWORD, _CT_M98 = range(3)
#: #<_coord_system> for G54..G59.3 (LinuxCNC reports the G code x10).
_COORD_SYSTEM_CODES = (540, 550, 560, 570, 580, 590, 591, 592, 593)
DEFAULT_MAX_ITERATIONS = 10_000_000


def _control_position(line: str) -> int:
    """Where the O-word (or a leading M98/M99) of a normalised line starts, else -1."""
    c = line[0]
    if c not in "/nom":
        return -1
    pos = 1 if c == "/" else 0
    if line.startswith("n", pos):
        pos += 1
        while pos < len(line) and (line[pos].isdigit() or line[pos] == "."):
            pos += 1
    if line.startswith("o", pos):
        return pos
    if line.startswith(("m98", "m99"), pos) and not line[pos + 3:pos + 4].isdigit():
        return pos
    return -1


def _o_keyword(line: str, pos: int) -> tuple[int, int]:
    for keyword, o_type in _O_KEYWORDS:
        if line.startswith(keyword, pos):
            return o_type, pos + len(keyword)
    if pos >= len(line) or line[pos] in "(;":
        return _O_BARE, pos  # Fanuc-style program number: "O2000" alone
    return _O_NONE, pos


def _compile_control(line: str, pos: int) -> tuple[int | None, str | None, int]:
    """(O-word type, label, position after the keyword); type None: a label computed at run time."""
    if line[pos] == "m":
        return (_M98 if line.startswith("m98", pos) else _M99), None, pos + 3
    pos += 1
    if line.startswith("<", pos):
        end = line.find(">", pos + 1)
        if end < 0:
            raise GCodeError("O-word name not terminated: '>' is missing")
        label = line[pos + 1:end]
        pos = end + 1
    else:
        match = _O_NUMBER.match(line, pos)
        if match is None:
            return None, None, pos
        label = str(int(match.group()))
        pos = match.end()
    o_type, pos = _o_keyword(line, pos)
    return o_type, label, pos


def _check_after_o_word(line: str, pos: int) -> None:
    """After an O-word and its expression LinuxCNC allows only comments."""
    while pos < len(line):
        c = line[pos]
        if c == ";":
            return
        if c != "(":
            raise GCodeError(f"unexpected character after O-word: {line[pos:pos + 12]!r}")
        pos = line.index(")", pos) + 1


def _read_m98(line: str, pos: int, params: Parameters) -> tuple[str, int | None, int]:
    """`M98 P<number> [L<count>]`: the subprogram's label, the repeat count (None without L)."""
    words: dict[str, float] = {}
    while pos < len(line):
        c = line[pos]
        if c == "(":
            pos = line.index(")", pos) + 1
        elif c == ";":
            pos = len(line)
        elif c == "p" or c == "l":
            if c in words:
                raise GCodeError(f"multiple {c.upper()} words on one line")
            words[c], pos = read_real_value(line, pos + 1, params)
        else:
            raise GCodeError(f"only P and L words may follow M98, not {c.upper()!r}")
    if "p" not in words:
        raise GCodeError("M98 needs a P word (the subprogram number)")
    if words["p"] < 0.0:
        raise GCodeError(f"negative P word: {words['p']:g}")
    number = as_integer(words["p"], "M98 P word")
    repeat = _round_to_int(words["l"]) if "l" in words else None
    return str(number), repeat, pos


def _try_compile(line: str):
    try:
        return _compile_block(line)
    except (GCodeError, RecursionError, ValueError):
        return 1  # read directly each time: its error comes in the reader's order


def _read_arguments(line: str, pos: int, params: Parameters) -> tuple[list[float], int]:
    arguments: list[float] = []
    while pos < len(line) and line[pos] in "[(":
        if line[pos] == "(":
            pos = line.index(")", pos) + 1
            continue
        if len(arguments) >= _SUB_PARAMETERS:
            raise GCodeError(f"too many subroutine arguments (at most {_SUB_PARAMETERS})")
        value, pos = read_expression(line, pos, params)
        arguments.append(value)
    return arguments, pos


def _compile_arguments(line: str, pos: int) -> tuple[list, int]:
    fns = []
    while pos < len(line) and line[pos] in "[(":
        if line[pos] == "(":
            pos = line.index(")", pos) + 1
            continue
        if len(fns) >= _SUB_PARAMETERS:
            raise GCodeError("too many subroutine arguments")
        fn, pos = compile_expression(line, pos)
        fns.append(fn)
    return fns, pos


def _round_to_int(value: float) -> int:
    return int(round(value))  # half to even, as C's nearbyint


def _shown_label(name: str | None) -> str:
    label = (name or "").rpartition("#")[2]
    return label if label.isdigit() else f"<{label}>"


class _Source:
    """One file read into blocks: normalised text, kind and (for O-words) the compiled control."""

    __slots__ = ("name", "texts", "kinds", "controls", "next_control", "percent", "compiled", "expressions")

    def __init__(self, name: str):
        self.name = name
        self.texts: list[str] = []
        self.kinds: list[int] = []
        self.controls: dict[int, tuple] = {}
        self.next_control: list[int] = []
        self.percent: int | None = None
        # per line: None = not run yet, 0 = run once, 1 = not compilable, else `_compile_block` steps
        self.compiled: list = []
        self.expressions: dict[int, tuple] = {}  # compiled O-word expressions, by line index

    @classmethod
    def read(cls, name: str, text: str, percent_mode: bool | None, block_delete: bool,
             whole_file: bool = False) -> "_Source":
        """percent_mode None: decide from the text (the main program), else as given (a subroutine file)."""
        source = cls(name)
        lines = text.split("\n")
        if lines and lines[-1] == "":
            lines.pop()  # the newline that ends the last line
        if percent_mode is None:
            source.percent = _starts_with_percent(lines)
            percent_mode = source.percent is not None
        texts, kinds, controls = source.texts, source.kinds, source.controls
        for index, raw in enumerate(lines):
            try:
                line = normalize_line(raw)
            except GCodeError as error:
                texts.append(error.message)
                kinds.append(_ERROR)
                continue
            texts.append(line)
            if not line:
                kinds.append(_BLANK)
            elif percent_mode and line == "%":
                kinds.append(_PERCENT)
            elif block_delete and line[0] == "/":
                kinds.append(_BLANK)
            elif line[0] not in "/nom":      # the common case: no O-word, M98 or M99 can start it
                kinds.append(_PLAIN)
            else:
                pos = _control_position(line)
                if pos < 0:
                    kinds.append(_PLAIN)
                    continue
                try:
                    controls[index] = _compile_control(line, pos)
                    kinds.append(_CONTROL)
                except GCodeError as error:
                    texts[index] = error.message
                    kinds.append(_ERROR)
        # next_control[i]: the first line at or after i that skipping must look at
        following = len(kinds)
        next_control = [following] * len(kinds)
        for index in range(len(kinds) - 1, -1, -1):
            if kinds[index] > _PLAIN:
                following = index
            next_control[index] = following
        source.next_control = next_control
        source.compiled = [None] * len(kinds)
        return source


class _Label:
    """An O-word label LinuxCNC has seen (its offset_map): type, where, repeat count."""

    __slots__ = ("type", "where", "repeat_count")

    def __init__(self, o_type: int, where: tuple):
        self.type = o_type
        self.where = where
        self.repeat_count = -1


class _Frame:
    """One call level: the subroutine, how it was called, where to return, saved #1-#30, locals."""

    __slots__ = ("name", "call_type", "saved", "return_to", "locals", "m98_count")

    def __init__(self, name: str | None, call_type: int):
        self.name = name
        self.call_type = call_type
        self.saved: list[float] = []
        self.return_to: tuple | None = None
        self.locals: dict[str, float] = {}
        self.m98_count = -1


# ---------------------------------------------------------------------------------------------
# the interpreter
# ---------------------------------------------------------------------------------------------
_PLANE_OF_G = {170: "XY", 180: "XZ", 190: "YZ"}
_MOTION_KIND = {0: "rapid", 10: "feed"}


class _Interpreter:
    """The machine state while a program runs. All lengths in mm."""

    def __init__(self, filename: str, start: Sequence[float] | None, tool_table: Mapping[int, float] | None,
                 work_offsets: Mapping[str, Sequence[float]] | None, home: Sequence[float] | None,
                 block_delete: bool, subroutine_path: Sequence[str], program_folder: str | None,
                 max_iterations: int):
        self.filename = filename
        self.tool_table = _check_tool_table(tool_table)
        self.offsets = _check_work_offsets(work_offsets)
        self.home = _vector(home, "home") if home is not None else (0.0, 0.0, 0.0)
        self.block_delete = block_delete
        self.params = Parameters()
        self.coordinate_system = 0               # index into COORDINATE_SYSTEMS
        # Position of the controlled point in the active coordinate system (LinuxCNC's current_x..z).
        if start is None:  # machine zero, as LinuxCNC starts
            start = tuple(-v for v in self.offsets[0])
        self.position = list(_vector(start, "start"))
        self.inches = False
        self.absolute = True                     # G90
        self.absolute_centers = False            # G91.1 is LinuxCNC's default
        self.plane: str = "XY"
        self.motion: int | None = None           # G80 / none at start, as LinuxCNC
        self.feed = 0.0
        self.feed_number = 0.0                   # F as programmed (#<_feed>, as rs274 reports it)
        self.speed = 0.0
        self.spindle = "off"
        self.tool = 0
        self.selected_tool = 0
        self.tool_length_offset = 0.0
        self.moves: list[Move] = []
        self.tool_changes: list[ToolChange] = []
        self.line = 0
        # O-word state, as LinuxCNC keeps it (interp_internal.hh: setup_struct)
        self.subroutine_path = list(subroutine_path)
        self.program_folder = program_folder
        self.max_iterations = max_iterations
        self.main: _Source | None = None
        self.source: _Source | None = None       # the file being executed
        self.move_file: str | None = None        # its name for Move.file (None: the main program)
        self.frames = [_Frame(None, _CT_NONE)]   # frames[0]: the main program
        self.params.locals = self.frames[0].locals
        self.labels: dict[str, _Label] = {}      # offset_map
        self.sub_files: dict[str, _Source | None] = {}
        self.skipping: str | None = None         # skipping_o: the label being skipped to
        self.skipping_to_sub: str | None = None
        self.skipping_start: tuple | None = None
        self.defining_sub = False
        self.sub_name: str | None = None
        self.executed_if = False
        self.doing_break = False
        self.doing_continue = False
        self.return_value = 0.0
        self.value_returned = 0.0
        self._install_predefined()

    # -- frames ---------------------------------------------------------------------------------
    def _reported(self, position: Sequence[float]) -> Vec3:
        """Active-system coordinates -> G54 frame."""
        active = self.offsets[self.coordinate_system]
        g54 = self.offsets[0]
        return (position[0] + active[0] - g54[0], position[1] + active[1] - g54[1],
                position[2] + active[2] - g54[2])

    @property
    def scale(self) -> float:
        return MM_PER_INCH if self.inches else 1.0

    # -- running --------------------------------------------------------------------------------
    def run(self, main: "_Source") -> Program:
        """Execute the program read into `main`: LinuxCNC's read/execute loop over block indices."""
        self.main = self.source = main
        source = main
        percent = main.percent
        index = percent + 1 if percent is not None else 0
        end, end_line = "EOF", len(main.texts)
        warnings: list[tuple[int, str]] = []
        executed = 0
        limit = self.max_iterations
        run_line = self._run_line
        try:
            while True:
                texts, kinds, compiled = source.texts, source.kinds, source.compiled
                count = len(texts)
                while index < count:
                    kind = kinds[index]
                    if kind == _BLANK:
                        index += 1
                        continue
                    executed += 1
                    if executed > limit:
                        self.line = index + 1
                        raise GCodeError(
                            f"stopped after {limit:,} executed lines (machine.max_iterations): the "
                            f"program seems to loop forever")
                    if kind == _PLAIN:
                        if self.skipping is not None:
                            index = source.next_control[index]
                            continue
                        self.line = index + 1
                        steps = compiled[index]
                        if steps is None:        # first run: read directly, compile if it runs again
                            compiled[index] = 0
                            stop = run_line(texts[index])
                        elif steps == 0:
                            compiled[index] = steps = _try_compile(texts[index])
                            stop = run_line(texts[index], steps)
                        else:
                            stop = run_line(texts[index], steps)
                        if stop:
                            if stop == "M99" and self.call_level:
                                raise GCodeError("M99 ends a subprogram only at the start of a line")
                            return self._finish(stop, index + 1, source, warnings)
                        index += 1
                        continue
                    self.line = index + 1
                    if kind == _CONTROL:
                        control = source.controls[index]
                        if control[0] == _M99 and not self.call_level:
                            # M99 in the main program ends it (LinuxCNC without loop_on_main_m99).
                            if self.skipping is not None:
                                index += 1
                                continue
                            stop = run_line(texts[index])
                            return self._finish(stop or "M99", index + 1, source, warnings)
                        source, index = self._control(source, index, control)
                        if source is not self.source:
                            self.source = source
                            self.move_file = None if source is main else source.name
                        break  # the source may have changed
                    if kind == _ERROR:
                        raise GCodeError(texts[index])
                    # _PERCENT: the closing percent line ends the program
                    if self.skipping is not None:
                        self._unterminated()
                    if self.call_level:
                        self._end_inside_call(source)
                    return self._finish("%", index + 1, source, warnings)
                else:
                    # end of the file
                    self.line = count
                    if self.skipping is not None:
                        self._unterminated()
                    if self.call_level:
                        self._end_inside_call(source)
                    missing = "the closing percent sign" if percent is not None else "a program end (M2 or M30)"
                    warnings.append((count, f"file ended without {missing}; "
                                            f"LinuxCNC reports this as an error, the program is taken as ended here"))
                    return self._finish(end, end_line, source, warnings)
        except GCodeError as error:
            if error.line is not None:
                raise
            raise GCodeError(error.message, source.name, self.line) from None

    def _finish(self, end: str, end_line: int, source: "_Source", warnings) -> Program:
        tools_used: list[int] = []
        for move in self.moves:
            tool = move.effective_tool
            if tool and tool not in tools_used:
                tools_used.append(tool)
        return Program(filename=self.filename, moves=self.moves, tool_changes=self.tool_changes,
                       tools_used=tuple(tools_used), end=end, end_line=end_line, warnings=warnings,
                       end_file=None if source is self.main else source.name)

    def _run_line(self, line: str, steps: tuple | int | None = None) -> str | None:
        try:
            if steps is None or steps == 1:
                block = _read_block(line, self.params)
            else:
                block = _run_compiled(steps, self.params)
        except GCodeError:
            self.params.discard()
            raise
        except RecursionError:
            self.params.discard()
            raise GCodeError("expression nested too deeply") from None
        motion = self._check(block)
        self.params.commit()
        return self._execute(block, motion)

    # -- O-words (LinuxCNC's read_o and convert_control_functions) -------------------------------
    @property
    def call_level(self) -> int:
        return len(self.frames) - 1

    def _unterminated(self) -> None:
        """The file ended while skipping forward to `self.skipping`: name what was never found."""
        name = self.skipping
        start_source, start_index = self.skipping_start
        self.line = start_index + 1
        label = self.labels.get(name)
        shown = _shown_label(name)
        if self.skipping_to_sub is not None:
            file = self.sub_files.get(name)
            if file is not None:
                message = f"subroutine o{shown} not found: {file.name} has no 'o{shown} sub'"
            else:
                message = (f"subroutine o{shown} not found: no {name}.ngc in the subroutine path and no "
                           f"'o{shown} sub' after the call")
        elif label is None:
            message = f"o{shown} not found before the end of the file"
        else:
            closing = {_O_SUB: "endsub", _O_IF: "else, elseif or endif", _O_WHILE: "endwhile",
                       _O_DO: "while", _O_REPEAT: "endrepeat"}.get(label.type, "end")
            message = f"'o{shown} {_O_NAMES[label.type]}' has no matching 'o{shown} {closing}' before the end of the file"
        raise GCodeError(message, start_source.name, self.line)

    def _end_inside_call(self, source: "_Source") -> None:
        shown = _shown_label(self.frames[-1].name)
        raise GCodeError(f"the file ended inside subroutine o{shown} (no endsub, return or M99)",
                         source.name, self.line)

    def _control(self, source: "_Source", index: int, control) -> tuple["_Source", int]:
        """Read and execute one O-word (or M98/M99) line; returns where reading continues."""
        line = source.texts[index]
        params = self.params
        o_type, label, pos = control
        skipping = self.skipping
        if o_type is None:  # a computed label: o#1, o[...]
            number, pos = read_integer_value(line, pos, params, "O-word number")
            label = str(number)
            o_type, pos = _o_keyword(line, pos)
        if o_type == _M98:
            label, repeat, pos = _read_m98(line, pos, params)
        elif o_type == _M99:
            label = self.frames[-1].name
        if o_type in _GLOBAL_O:
            name = label
        else:
            scope = self.frames[-1].name if self.call_level else (self.sub_name if self.defining_sub else "")
            name = f"{scope}#{label}"
        test = 0.0
        arguments: list[float] = []
        # -- reading (read_o): what is evaluated depends on what is being skipped --
        if o_type == _O_SUB or o_type == _O_BARE:
            if self.defining_sub:
                raise GCodeError("nested subroutine definition (a 'sub' inside another 'sub')")
        elif o_type == _O_ENDSUB or o_type == _O_RETURN or o_type == _M99:
            if o_type == _M99 and self.defining_sub:
                raise GCodeError("found 'M99' instead of 'O endsub' after 'O sub'")
            if skipping is not None and skipping != name:
                return source, index + 1
            if o_type != _M99 and line.startswith("[", pos):
                self.return_value, pos = self._expression(source, index, line, pos)
                self.value_returned = 1.0
            else:
                self.return_value = 0.0
                self.value_returned = 0.0
        elif self.defining_sub:
            return source, index + 1            # LinuxCNC evaluates nothing inside a definition
        elif o_type == _O_CALL:
            if skipping is not None:
                return source, index + 1
            arguments, pos = self._arguments(source, index, line, pos)
        elif o_type in _TESTED_O:
            if skipping is not None and skipping != name:
                return source, index + 1
            if not line.startswith("[", pos):
                raise GCodeError(f"left bracket missing after '{_O_NAMES[o_type]}'")
            test, pos = self._expression(source, index, line, pos)
        elif o_type == _O_NONE:
            raise GCodeError(f"unknown command in O line: {line[pos:pos + 12]!r}")
        if skipping is None:
            _check_after_o_word(line, pos)
        # -- executing (convert_control_functions) --
        if skipping is not None and skipping != name:
            return source, index + 1
        if self.skipping_to_sub is not None and o_type != _O_SUB and o_type != _O_BARE:
            return source, index + 1
        labels = self.labels
        here = (source, index)
        if o_type == _O_SUB or o_type == _O_BARE:
            frame = self.frames[-1]
            if o_type == _O_BARE and frame.call_type not in (_CT_M98, _CT_NONE):
                raise GCodeError("a Fanuc-style 'O....' subprogram must be called with M98")
            if o_type == _O_SUB and frame.call_type not in (_CT_OWORD, _CT_NONE):
                raise GCodeError("an 'O.... sub' subroutine must be called with 'O.... call'")
            if skipping is not None:
                self._save_label(name, o_type, source, index)
                self.skipping = None
            self.skipping_to_sub = None
            if o_type == _O_SUB and not self.call_level:  # a definition: skip to its endsub
                self._save_label(name, o_type, source, index)
                self.skipping = name
                self.skipping_start = here
                self.defining_sub = True
                self.sub_name = name
            return source, index + 1
        if o_type == _O_ENDSUB or o_type == _O_RETURN or o_type == _M99:
            if not self.call_level and self.sub_name is None:
                raise GCodeError(f"'{_O_NAMES[o_type]}' outside a subroutine")
            frame = self.frames[-1]
            if frame.call_type == _CT_M98 and o_type != _M99:
                raise GCodeError("a Fanuc-style 'O....' subprogram must end with M99")
            if frame.call_type == _CT_OWORD and o_type == _M99:
                raise GCodeError("an 'O.... sub' subroutine must end with 'O.... endsub' or 'O.... return', not M99")
            if skipping is not None and o_type == _O_ENDSUB:
                self.skipping = None
            if self.call_level:
                self.frames.pop()
                if frame.call_type != _CT_M98:
                    numbered = params.numbered
                    for number, value in enumerate(frame.saved, 1):
                        numbered[number] = value
                caller = self.frames[-1]
                params.locals = caller.locals
                self.sub_name = caller.name if self.call_level else None
                return frame.return_to
            if o_type == _O_ENDSUB:
                if not self.defining_sub:
                    raise GCodeError("'endsub' outside a subroutine definition")
                self.skipping = None
                self.defining_sub = False
                self.sub_name = None
            return source, index + 1
        if o_type == _O_CALL or o_type == _M98:
            return self._call(name, o_type, arguments, repeat if o_type == _M98 else None, source, index)
        if o_type == _O_DO:
            self.skipping = None
            if name not in labels:
                self._save_label(name, o_type, source, index)
            return source, index + 1
        if o_type == _O_REPEAT:
            label_ = labels.get(name)
            if label_ is None:
                label_ = self._save_label(name, o_type, source, index)
            elif label_.where != here:
                raise self._duplicate(name, label_)
            self.skipping = None
            if label_.type == _O_REPEAT:
                if label_.repeat_count == -1:
                    label_.repeat_count = _round_to_int(test)
                if label_.repeat_count > 0:
                    label_.repeat_count -= 1
                else:
                    self.skipping = name
                    self.skipping_start = here
                    label_.repeat_count = -1
            return source, index + 1
        if o_type == _O_WHILE:
            label_ = labels.get(name)
            if label_ is None:
                label_ = self._save_label(name, o_type, source, index)
            elif label_.type != _O_DO and label_.where != here:
                raise self._duplicate(name, label_)
            self.skipping = None
            if label_.type == _O_WHILE:
                if test == 0.0:
                    self.skipping = name
                    self.skipping_start = here
                return source, index + 1
            # the end of a do ... while loop
            if test != 0.0 and not self.doing_break:
                return label_.where
            self.doing_break = False
            return source, index + 1
        if o_type == _O_IF:
            label_ = labels.get(name)
            if label_ is None:
                self._save_label(name, o_type, source, index)
            elif label_.where != here:
                raise self._duplicate(name, label_)
            if test != 0.0:
                self.skipping = None
                self.executed_if = True
            else:
                self.skipping = name
                self.skipping_start = here
                self.executed_if = False
            return source, index + 1
        # the closing and inner words need their opening label
        label_ = labels.get(name)
        keyword = _O_NAMES[o_type]
        if label_ is None:
            raise GCodeError(f"'o{_shown_label(label)} {keyword}' has no opening "
                             f"'o{_shown_label(label)} {_OPENERS[o_type]}'")
        if label_.type not in _OPENER_TYPES[o_type]:
            raise GCodeError(f"'o{_shown_label(label)} {keyword}' does not match "
                             f"'o{_shown_label(label)} {_O_NAMES[label_.type]}' on line {label_.where[1] + 1}")
        if o_type == _O_ELSEIF:
            if self.executed_if:
                self.skipping = name
                self.skipping_start = here
            elif test != 0.0:
                self.skipping = None
                self.executed_if = True
            return source, index + 1
        if o_type == _O_ELSE:
            if self.executed_if:
                self.skipping = name
                self.skipping_start = here
            elif skipping == name:
                self.executed_if = True
                self.skipping = None
            return source, index + 1
        if o_type == _O_ENDIF:
            self.skipping = None
            self.executed_if = True
            return source, index + 1
        if o_type == _O_BREAK:
            self.skipping = name
            self.skipping_start = here
            self.doing_break = True
            return source, index + 1
        if o_type == _O_CONTINUE:
            if skipping != name:
                self.skipping = name
                self.skipping_start = here
                self.doing_continue = True
            return source, index + 1
        # endwhile, endrepeat
        if skipping == name:
            self.skipping = None
            if not self.doing_continue:
                return source, index + 1
            self.doing_continue = False
        return label_.where

    def _expression(self, source: "_Source", index: int, line: str, pos: int) -> tuple[float, int]:
        """The `[...]` of an O-word line, compiled on its first run."""
        cached = source.expressions.get(index)
        if cached is None:
            try:
                cached = compile_expression(line, pos)
            except (GCodeError, RecursionError):
                cached = (None, pos)
            source.expressions[index] = cached
        fn, end = cached
        if fn is None:
            return read_expression(line, pos, self.params)
        return fn(self.params), end

    def _arguments(self, source: "_Source", index: int, line: str, pos: int) -> tuple[list[float], int]:
        """`o<name> call [a] [b] ...`: the argument values, compiled on the first run."""
        cached = source.expressions.get(index)
        if cached is None:
            try:
                cached = _compile_arguments(line, pos)
            except (GCodeError, RecursionError):
                cached = (None, pos)
            source.expressions[index] = cached
        fns, end = cached
        if fns is None:
            return _read_arguments(line, pos, self.params)
        params = self.params
        return [fn(params) for fn in fns], end

    def _duplicate(self, name: str, label: "_Label") -> GCodeError:
        shown = _shown_label(name.rpartition("#")[2])
        return GCodeError(f"duplicate O-word label o{shown}: already used on line {label.where[1] + 1}")

    def _save_label(self, name: str, o_type: int, source: "_Source", index: int) -> "_Label":
        known = self.labels.get(name)
        if known is not None:
            shown = _shown_label(name)
            if known.where == (source, index):
                raise GCodeError(f"'o{shown} sub' found in an illegal location: the program reached "
                                 f"the definition of a subroutine it had already called")
            raise GCodeError(f"subroutine o{shown} is already defined (line {known.where[1] + 1} of "
                             f"{known.where[0].name})")
        label = _Label(o_type, (source, index))
        self.labels[name] = label
        return label

    def _call(self, name: str, o_type: int, arguments: list[float], repeat: int | None,
              source: "_Source", index: int) -> tuple["_Source", int]:
        """LinuxCNC's enter_context + execute_call: a new frame, arguments, the jump to the body."""
        if len(self.frames) >= _SUB_LEVELS:
            raise GCodeError(f"too many nested subroutine calls (LinuxCNC allows {_SUB_LEVELS - 1} levels)")
        params = self.params
        caller = self.frames[-1]
        self.skipping = None
        frame = _Frame(name, _CT_M98 if o_type == _M98 else _CT_OWORD)
        if o_type != _M98:  # M98 passes #1-#30 through from the caller
            numbered = params.numbered
            frame.saved = [numbered.get(number, 0.0) for number in range(1, _SUB_PARAMETERS + 1)]
            for number in range(1, _SUB_PARAMETERS + 1):
                numbered[number] = arguments[number - 1] if number <= len(arguments) else 0.0
        frame.return_to = (source, index + 1)
        if repeat is not None:  # M98 with an L word: come back to this line until the count runs out
            if caller.m98_count == -1:
                caller.m98_count = repeat
            caller.m98_count -= 1
            if caller.m98_count > 0:
                frame.return_to = (source, index)
            else:
                caller.m98_count = -1
        self.frames.append(frame)
        params.locals = frame.locals
        self.sub_name = name
        if repeat == 0:  # "M98 L0": LinuxCNC enters the frame but skips the call
            return source, index + 1
        label = self.labels.get(name)
        if label is not None:
            return label.where
        found = self._find_subroutine_file(name)
        self.skipping = name
        self.skipping_to_sub = name
        self.skipping_start = (source, index)
        if found is not None:
            return found, 0
        return source, index + 1

    def _find_subroutine_file(self, name: str) -> "_Source | None":
        """`name.ngc` in the subroutine path, then in the program's own folder (read once, kept)."""
        if name in self.sub_files:
            return self.sub_files[name]
        found = None
        folders = list(self.subroutine_path)
        if self.program_folder is not None:
            folders.append(self.program_folder)
        for folder in folders:
            path = os.path.join(folder, f"{name}.ngc")
            if os.path.isfile(path):
                text, shown = _read_source(os.fspath(path), None)
                found = _Source.read(shown, text, self.main.percent is not None, self.block_delete,
                                     whole_file=True)
                break
        self.sub_files[name] = found
        return found

    # -- predefined parameters ------------------------------------------------------------------
    def _install_predefined(self) -> None:
        p = self.params
        scale = lambda: MM_PER_INCH if self.inches else 1.0  # noqa: E731
        p.predefined.update({
            "_x": lambda: self.position[0] / scale(),
            "_y": lambda: self.position[1] / scale(),
            "_z": lambda: self.position[2] / scale(),
            "_metric": lambda: 0.0 if self.inches else 1.0,
            "_imperial": lambda: 1.0 if self.inches else 0.0,
            "_absolute": lambda: 1.0 if self.absolute else 0.0,
            "_incremental": lambda: 0.0 if self.absolute else 1.0,
            "_ijk_absolute_mode": lambda: 1.0 if self.absolute_centers else 0.0,
            "_feed": lambda: self.feed_number,
            "_rpm": lambda: self.speed,
            "_current_tool": lambda: float(self.tool),
            "_selected_tool": lambda: float(self.selected_tool),
            "_coord_system": lambda: float(_COORD_SYSTEM_CODES[self.coordinate_system]),
            "_plane": lambda: {"XY": 170.0, "XZ": 180.0, "YZ": 190.0}[self.plane],
            "_motion_mode": lambda: float(self.motion if self.motion is not None else 800),
            "_units_per_minute": lambda: 1.0,
            "_inverse_time": lambda: 0.0,
            "_units_per_rev": lambda: 0.0,
            "_tool_offset": lambda: 1.0 if self.tool_length_offset else 0.0,
            "_line": lambda: float(self.line),
            "_value": lambda: self.return_value,
            "_value_returned": lambda: self.value_returned,
            "_call_level": lambda: float(self.call_level),
        })
        p.system.update({
            5220: lambda: float(self.coordinate_system + 1),
            5400: lambda: float(self.tool),
            5420: lambda: self.position[0] / scale(),
            5421: lambda: self.position[1] / scale(),
            5422: lambda: self.position[2] / scale(),
            **{number: (lambda: 0.0) for number in range(5423, 5429)},  # A B C U V W: always 0
        })

    # -- checks (LinuxCNC's enhance_block and check_items) ---------------------------------------
    def _check(self, block: _Block) -> int | None:
        """Validate the block against the state; return the motion it will make (G code x10) or None."""
        words = block.words
        has_axes = "x" in words or "y" in words or "z" in words
        has_ijk = "i" in words or "j" in words or "k" in words
        mode0 = block.g.get(0)
        mode1 = block.g.get(1)
        motion: int | None = None
        if mode1 is not None:
            if mode1 == 800:
                if has_axes and mode0 != 280:
                    raise GCodeError("cannot use axis values with G80")
            elif mode0 == 280:
                raise GCodeError("cannot use two G codes that both use axis values (G28 and "
                                 f"{_g_name(mode1)})")
            motion = mode1
        elif mode0 == 280:
            pass
        elif has_axes:
            if self.motion is None or self.motion == 800:
                raise GCodeError("cannot use axis values without a G code that uses them "
                                 "(no motion mode is active)")
            motion = self.motion
        elif has_ijk and self.motion in (20, 30):
            motion = self.motion

        is_arc = motion in (20, 30)
        if mode0 == 40:
            if "p" not in words:
                raise GCodeError("dwell time missing with G4 (P word)")
            if words["p"] < 0.0:
                raise GCodeError(f"negative dwell time with G4: P{words['p']:g}")
            if mode1 in (20, 30):
                raise GCodeError("G4 not allowed with G2 or G3 because they both use P")
        elif mode0 == 530:
            if motion not in (0, 10):
                raise GCodeError("must use G0 or G1 with G53")
            if block.g.get(3) == 910 or (block.g.get(3) != 900 and not self.absolute):
                raise GCodeError("cannot use G53 incremental")
        if "h" in words and block.g.get(8) != 430:
            raise GCodeError("H word with no G43 to use it")
        for letter in "ijk":
            if letter in words and not is_arc:
                raise GCodeError(f"{letter.upper()} word with no G2 or G3 to use it")
        if "p" in words:
            if mode0 != 40 and block.g.get(13) != 640 and not is_arc:
                raise GCodeError("P word with no G2, G3, G4 or G64 to use it")
            if is_arc:
                turns = round(words["p"])
                if abs(turns - words["p"]) > _ARC_P_SLACK:
                    raise GCodeError(f"P value not an integer with G2 or G3: P{words['p']:g}")
                if turns < 1:
                    raise GCodeError(f"P value should be 1 or greater with G2 or G3: P{words['p']:g}")
        if "q" in words and block.g.get(13) != 640:
            raise GCodeError("Q word with no G64 to use it")
        if "r" in words and not is_arc:
            raise GCodeError("R word with no G2 or G3 to use it")
        return motion

    # -- execution (LinuxCNC's execute_block order) ---------------------------------------------
    def _execute(self, block: _Block, motion: int | None) -> str | None:
        words = block.words
        g = block.g
        if "f" in words:
            self.feed = words["f"] * self.scale        # the units in force before this line's G20/G21
            self.feed_number = words["f"]
            if not math.isfinite(self.feed):
                raise GCodeError("feed rate out of range")
        if "s" in words:
            self.speed = words["s"]
        if "t" in words:
            tool = int(words["t"])
            self._check_tool(tool)
            self.selected_tool = tool
        if block.m.get(6) == 6:  # LinuxCNC stops the spindle for a tool change
            self.tool = self.selected_tool
            self.spindle = "off"
            self.tool_changes.append(ToolChange(self.line, self.tool, len(self.moves), self.move_file))
        spindle = block.m.get(7)
        if spindle is not None:
            self.spindle = {3: "cw", 4: "ccw", 5: "off"}[spindle]
        # coolant (group 8) has no effect on the geometry; G4 dwells only in time.
        if 2 in g:
            self.plane = _PLANE_OF_G[g[2]]
        if 6 in g:
            self.inches = g[6] == 200
        # group 7: only G40 is accepted, and cutter compensation is never on.
        if 8 in g:
            self._set_tool_length_offset(g[8], words)
        if 12 in g:
            self._set_coordinate_system(COORDINATE_SYSTEMS.index(_g_name(g[12])))
        # group 13 (G61, G61.1, G64 P Q), 10 (G98/G99), 14 (G97), 15 (G8), 5 (G94): no geometric effect.
        if 3 in g:
            self.absolute = g[3] == 900
        if 4 in g:
            self.absolute_centers = g[4] == 901
        if g.get(0) == 280:
            self._home(words)
        if motion is not None:
            self._motion(motion, block)
        stop = block.m.get(4)
        if stop == 2:
            return "M2"
        if stop == 30:
            return "M30"
        if stop == 99:
            return "M99"
        return None

    def _check_tool(self, tool: int) -> None:
        if self.tool_table is not None and tool != 0 and tool not in self.tool_table:
            raise GCodeError(f"requested tool {tool} not found in the tool table")

    def _set_tool_length_offset(self, code: int, words: dict[str, float]) -> None:
        if code == 490:
            offset = 0.0
        else:
            tool = int(words["h"]) if "h" in words else self.tool
            self._check_tool(tool)
            offset = 0.0 if self.tool_table is None or tool == 0 else self.tool_table[tool]
        # The machine does not move: the controlled point's Z changes by the change of offset.
        self.position[2] += self.tool_length_offset - offset
        self.tool_length_offset = offset

    def _set_coordinate_system(self, index: int) -> None:
        old, new = self.offsets[self.coordinate_system], self.offsets[index]
        for axis in range(3):
            self.position[axis] += old[axis] - new[axis]
        self.coordinate_system = index

    def _machine_to_program(self, machine: Sequence[float]) -> list[float]:
        offset = self.offsets[self.coordinate_system]
        return [machine[0] - offset[0], machine[1] - offset[1],
                machine[2] - offset[2] - self.tool_length_offset]

    def _ends(self, block: _Block) -> list[float]:
        """End point in the active system (LinuxCNC's find_ends)."""
        words = block.words
        scale = self.scale
        end = list(self.position)
        if block.g.get(0) == 530:
            target = self._machine_to_program([words.get(a, 0.0) * scale for a in _AXIS_WORDS])
            for axis, letter in enumerate(_AXIS_WORDS):
                if letter in words:
                    end[axis] = target[axis]
        else:
            for axis, letter in enumerate(_AXIS_WORDS):
                if letter in words:
                    value = words[letter] * scale
                    end[axis] = value if self.absolute else end[axis] + value
        return end

    def _emit(self, kind: MoveKind, end: list[float], **arc) -> None:
        if not all(math.isfinite(v) for v in end):
            raise GCodeError("coordinate out of range")
        self.moves.append(Move(
            kind=kind, start=self._reported(self.position), end=self._reported(end), line=self.line,
            feed=self.feed, tool=self.tool, selected_tool=self.selected_tool, spindle=self.spindle,
            spindle_speed=self.speed, tool_length_offset=self.tool_length_offset,
            file=self.move_file, **arc))
        self.position = end

    def _home(self, block_words: dict[str, float]) -> None:
        """G28: rapid to the intermediate point (the axis words, if any), then home those axes (all if none)."""
        block = _Block()
        block.words = block_words
        via = self._ends(block)
        self._emit("rapid", via)
        home = self._machine_to_program(self.home)
        named = [axis for axis, letter in enumerate(_AXIS_WORDS) if letter in block_words]
        end = list(via)
        for axis in named or range(3):
            end[axis] = home[axis]
        self._emit("rapid", end)

    def _motion(self, motion: int, block: _Block) -> None:
        self.motion = motion
        if motion == 800:
            return
        if motion in (0, 10):
            if motion == 10 and self.feed == 0.0:
                raise GCodeError("cannot do G1 with zero feed rate")
            self._emit(_MOTION_KIND[motion], self._ends(block))
            return
        self._arc(motion == 20, block)

    def _arc(self, clockwise: bool, block: _Block) -> None:
        words = block.words
        first, second, _normal = arcs.PLANE_AXES[self.plane]
        letters = {0: "i", 1: "j", 2: "k"}
        offset_letters = (letters[first], letters[second])
        has_ijk = any(letter in words for letter in "ijk")
        if "r" not in words and not has_ijk:
            raise GCodeError("R, I, J, K words all missing for arc")
        if "r" in words and has_ijk:
            raise GCodeError("mixed radius-IJK format for arc (R together with I, J or K)")
        if self.feed == 0.0:
            raise GCodeError("cannot make arc with zero feed rate")
        scale = self.scale
        if has_ijk:
            for letter in "ijk":
                if letter in words and letter not in offset_letters:
                    raise GCodeError(f"{letter.upper()} word given for arc in {self.plane} plane")
            for letter in offset_letters:
                if letter not in words and self.absolute_centers:
                    raise GCodeError(f"{letter.upper()} word missing in absolute center arc")
        else:
            axis_names = "XYZ"
            if _AXIS_WORDS[first] not in words and _AXIS_WORDS[second] not in words:
                raise GCodeError(f"{axis_names[first]} and {axis_names[second]} words missing for "
                                 f"arc in {self.plane} plane (an R-format arc needs an end point)")
        end = self._ends(block)
        start2 = (self.position[first], self.position[second])
        end2 = (end[first], end[second])
        if has_ijk:
            offsets = (words.get(offset_letters[0], 0.0) * scale, words.get(offset_letters[1], 0.0) * scale)
            if self.absolute_centers:
                center2 = offsets
            else:
                center2 = (start2[0] + offsets[0], start2[1] + offsets[1])
            arcs.check_center(start2, end2, center2, inches=self.inches)
        else:
            center2 = arcs.center_from_radius(start2, end2, words["r"] * scale, clockwise)
        center = list(self.position)
        center[first], center[second] = center2
        turns = round(words["p"]) if "p" in words else 1
        self._emit("arc", end, center=self._reported(center), plane=self.plane,
                   clockwise=clockwise, turns=turns)


def _starts_with_percent(lines: list[str]) -> int | None:
    """Index of the opening `%` line if the first non-blank line is only `%`, else None."""
    for index, raw in enumerate(lines):
        stripped = raw.strip()
        if stripped:
            return index if stripped == "%" else None
    return None


def _vector(value: Sequence[float], what: str) -> Vec3:
    try:
        x, y, z = (float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be three numbers (x, y, z) in mm, got {value!r}") from None
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise InputError(f"{what} must be finite, got {value!r}")
    return (x, y, z)


def _check_tool_table(table: Mapping[int, float] | None) -> dict[int, float] | None:
    if table is None:
        return None
    checked: dict[int, float] = {}
    for tool, length in table.items():
        if isinstance(tool, bool) or not isinstance(tool, int) or tool < 0:
            raise InputError(f"tool_table keys must be tool numbers >= 0, got {tool!r}")
        length = float(length)
        if not math.isfinite(length):
            raise InputError(f"tool_table[{tool}] must be a finite length offset in mm, got {length!r}")
        checked[tool] = length
    return checked


def _check_work_offsets(offsets: Mapping[str, Sequence[float]] | None) -> list[Vec3]:
    table = [(0.0, 0.0, 0.0)] * len(COORDINATE_SYSTEMS)
    for name, value in (offsets or {}).items():
        key = str(name).upper()
        if key not in COORDINATE_SYSTEMS:
            raise InputError(f"work_offsets keys must be one of {', '.join(COORDINATE_SYSTEMS)}, got {name!r}")
        table[COORDINATE_SYSTEMS.index(key)] = _vector(value, f"work_offsets[{name!r}]")
    return table


def _read_source(path_or_text: str | os.PathLike, filename: str | None) -> tuple[str, str]:
    if isinstance(path_or_text, os.PathLike) or (
            isinstance(path_or_text, str) and "\n" not in path_or_text and os.path.isfile(path_or_text)):
        path = os.fspath(path_or_text)
        try:
            with open(path, "rb") as handle:
                data = handle.read()
        except OSError as error:
            raise GCodeError(f"cannot read the program: {error.strerror}", filename or path) from None
        # Bytes beyond ASCII are only legal inside comments; latin-1 maps every byte to one character.
        return data.decode("latin-1"), filename or path
    if not isinstance(path_or_text, str):
        raise InputError(f"parse_program needs a path or the program text, got {type(path_or_text).__name__}")
    return path_or_text, filename or "<gcode>"


def parse_program(path_or_text: str | os.PathLike, *, filename: str | None = None,
                  start: Sequence[float] | None = None,
                  tool_table: Mapping[int, float] | None = None,
                  work_offsets: Mapping[str, Sequence[float]] | None = None,
                  home: Sequence[float] | None = None,
                  block_delete: bool = False,
                  subroutine_path: Sequence[str | os.PathLike] = (),
                  max_iterations: int = DEFAULT_MAX_ITERATIONS) -> Program:
    """Interpret a G-code program (LinuxCNC dialect) into canonical moves in mm.

    path_or_text : a path (`os.PathLike`, or a one-line str naming an existing file) or the program text
    filename : name used in messages (defaults to the path, or "<gcode>" for text)
    start : (3,) where the controlled point starts, mm, G54 frame; None (the default) starts at
        machine zero as LinuxCNC does, i.e. at minus the G54 offset ((0, 0, 0) without offsets)
    tool_table : {tool number: tool length offset in mm} for T/M6 checks and G43; None accepts any
        tool with length 0 (so G43 has no effect)
    work_offsets : {"G54".."G59.3": (x, y, z) offset from machine zero, mm}; missing systems are 0
    home : (3,) machine position of G28's home, mm (LinuxCNC's #5161-#5163), default (0, 0, 0)
    block_delete : the block-delete switch: when on, lines starting with `/` are skipped
        (off by default, as in LinuxCNC's rs274)
    subroutine_path : folders searched, in order, for `name.ngc` when `o<name> call` (or
        `M98 P<n>`) names a subroutine the program has not defined; the program's own folder
        (when it is read from a file) is searched last
    max_iterations : executed lines (loop iterations included) after which the program is taken
        to loop forever and stopped with an error

    Raises GCodeError(message, file, line) for anything the interpreter cannot execute.
    """
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise InputError(f"max_iterations must be an integer >= 1, got {max_iterations!r}")
    folders = [os.fspath(folder) for folder in subroutine_path]
    text, name = _read_source(path_or_text, filename)
    program_folder = None
    if isinstance(path_or_text, os.PathLike) or (isinstance(path_or_text, str) and "\n" not in path_or_text
                                                  and os.path.isfile(path_or_text)):
        program_folder = os.path.dirname(os.path.abspath(os.fspath(path_or_text)))
    interpreter = _Interpreter(name, start, tool_table, work_offsets, home, block_delete, folders,
                               program_folder, max_iterations)
    return interpreter.run(_Source.read(name, text, None, block_delete))
