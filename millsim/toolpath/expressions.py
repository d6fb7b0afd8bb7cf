"""Values inside a G-code line: numbers, parameters, `[expressions]` and unary functions (LinuxCNC rules).

The reader works on a line already normalised by `gcode.normalize_line` (lower case, no blanks
outside comments) and follows LinuxCNC's `interp_read.cc` closely, because that is what decides the
dialect's corner cases:

* a number is an optional sign, then digits with at most one `.` (`1.`, `.5`, `+2`); no exponent;
* a sign in front of anything that is not a digit or `.` is a unary operator (`-#1`, `-[1+2]`,
  `--1`, `-sin[30]`);
* binary operators, lowest first: `and or xor` < `eq ne gt ge lt le` < `+ -` < `* / mod` < `**`,
  all left-associative (so `2**3**2` is 64, as in LinuxCNC);
* `eq`/`ne` compare with LinuxCNC's `TOLERANCE_EQUAL` (1e-4); the other comparisons are exact;
* `mod` always returns a non-negative result; trigonometry is in degrees; `atan[y]/[x]` is the
  only form of `atan`; `round` rounds halves away from zero; `fix`/`fup` are floor/ceil;
* every value read (a number, a parameter, a function, a whole `[...]`) is checked for NaN and
  infinity; inside one bracket, IEEE arithmetic runs on as in C, so `[1 MOD 0 GT 0]` is 0 while
  `[1 MOD 0]` is an error, as in LinuxCNC.

Parameter reads see the values from before the current line: assignments are buffered by
`Parameters.assign` and applied by `Parameters.commit` once the whole line is read.
"""
from __future__ import annotations

import math
import re

from millsim.errors import GCodeError

__all__ = ["Parameters", "read_real_value", "read_integer_value", "read_expression", "USER_PARAMETERS"]

#: Numbered parameters a program may use freely (LinuxCNC: #1-#30 subroutine arguments, saved and
#: restored around each O-word call, #31-#5000 global). Of LinuxCNC's system parameters (#5001 and
#: up) only those in `Parameters.system` can be read; touching any other is an error rather than a
#: silently wrong 0.
USER_PARAMETERS = range(1, 5001)
_LINUXCNC_MAX_PARAMETER = 5601  # RS274NGC_MAX_PARAMETERS - 1

#: LinuxCNC's TOLERANCE_EQUAL (interp_internal.hh) used by EQ and NE.
TOLERANCE_EQUAL = 1e-4
#: How far from an integer a value may be where an integer is required (read_integer_value).
INTEGER_SLACK = 1e-4

_NUMBER = re.compile(r"[+-]?[0-9.]*")
_VALID_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)\Z")
_DIGITS = re.compile(r"[0-9]+(?![0-9.])")

# Binary operators: name -> precedence (LinuxCNC's `precedence()`); "]" closes an expression.
_BINARY_PRECEDENCE = {
    "]": 1,
    "and": 2, "or": 2, "xor": 2,
    "eq": 3, "ne": 3, "gt": 3, "ge": 3, "lt": 3, "le": 3,
    "+": 4, "-": 4,
    "*": 5, "/": 5, "mod": 5,
    "**": 6,
}
# Word operators, tried in this order at the current letter.
_WORD_OPERATORS = ("and", "mod", "xor", "or", "eq", "ne", "gt", "ge", "lt", "le")
_UNARY_NAMES = ("abs", "acos", "asin", "atan", "cos", "exists", "exp", "fix", "fup", "ln",
                "round", "sin", "sqrt", "tan")


class Parameters:
    """Numbered (`#12`) and named (`#<depth>`, `#<_global>`) parameters of one program run.

    Numbered user parameters read as 0.0 until set (as in LinuxCNC); a named parameter must be
    assigned before it is read. Names arrive lower-cased and without blanks, as LinuxCNC stores them.
    Scopes follow LinuxCNC: a name starting with `_` is global (`globals`); any other name is local
    to the running subroutine call (`locals`, swapped by the interpreter on call and return; the
    main program has its own). `predefined` maps read-only global names (`_x`, `_metric`, ...) to
    functions giving their value; `system` does the same for the numbered system parameters the
    interpreter models (#5220, #5400, #5420-#5428), which a program may read but not set.
    """

    def __init__(self) -> None:
        self.numbered: dict[int, float] = {}
        self.globals: dict[str, float] = {}
        self.locals: dict[str, float] = {}
        self.predefined: dict[str, object] = {}
        self.system: dict[int, object] = {}
        self._pending: list[tuple[int | str, float]] = []

    # reads ------------------------------------------------------------------------------------
    def read_numbered(self, index: int) -> float:
        if 0 < index < 5001:
            return self.numbered.get(index, 0.0)
        reader = self.system.get(index)
        if reader is not None:
            return reader()
        _check_numbered(index)
        return self.numbered.get(index, 0.0)  # #5599

    def read_named(self, name: str) -> float:
        if name.startswith("_"):
            reader = self.predefined.get(name)
            if reader is not None:
                return reader()
            scope = self.globals
        else:
            scope = self.locals
        try:
            return scope[name]
        except KeyError:
            raise GCodeError(f"named parameter #<{name}> is not defined") from None

    def exists(self, key: int | str) -> bool:
        if isinstance(key, int):
            return 1 <= key <= _LINUXCNC_MAX_PARAMETER
        if key.startswith("_"):
            return key in self.predefined or key in self.globals
        return key in self.locals

    # writes -----------------------------------------------------------------------------------
    def declare(self, name: str) -> None:
        """LinuxCNC creates a named parameter (value 0) as soon as its assignment is *read*."""
        if name.startswith("_"):
            if name not in self.predefined:  # assigning a predefined one fails at `commit`
                self.globals.setdefault(name, 0.0)
        else:
            self.locals.setdefault(name, 0.0)

    def assign(self, key: int | str, value: float) -> None:
        """Buffer an assignment; it takes effect at `commit`, once the whole line has been read."""
        if isinstance(key, int):
            _check_numbered(key)
        self._pending.append((key, value))

    def commit(self) -> None:
        """Apply the line's assignments (after its checks, where LinuxCNC stores them)."""
        for key, value in self._pending:
            if isinstance(key, int):
                self.numbered[key] = value
            elif key.startswith("_"):
                if key in self.predefined:
                    self._pending.clear()
                    raise GCodeError(f"cannot assign to read-only parameter #<{key}>")
                self.globals[key] = value
            else:
                self.locals[key] = value
        self._pending.clear()

    def discard(self) -> None:
        self._pending.clear()


#: LinuxCNC's switch for (DEBUG,...) and (PRINT,...) output: a program may set and read it; it
#: has no effect here, since those comments are not printed.
DEBUG_OUTPUT_PARAMETER = 5599


def _check_numbered(index: int) -> None:
    """An index a program may *set*: #1-#5000 and #5599 (other system parameters are read-only here)."""
    if index in USER_PARAMETERS or index == DEBUG_OUTPUT_PARAMETER:
        return
    if 1 <= index <= _LINUXCNC_MAX_PARAMETER:
        raise GCodeError(f"system parameter #{index} is not supported (only #1-#5000, and reading "
                         f"#5220, #5400, #5420-#5428; #5599 may be set)")
    raise GCodeError(f"parameter number #{index} is out of range")


# ---------------------------------------------------------------------------------------------
# readers: each takes the normalised line and a position, returns (value, new position)
# ---------------------------------------------------------------------------------------------
def read_real_value(line: str, pos: int, params: Parameters) -> tuple[float, int]:
    """Read a number, `#parameter`, `[expression]` or unary function starting at `line[pos]`."""
    if pos >= len(line):
        raise GCodeError("a value is missing at the end of the line")
    c = line[pos]
    nxt = line[pos + 1] if pos + 1 < len(line) else ""
    if c == "[":
        value, pos = _read_expression(line, pos, params)
    elif c == "#":
        value, pos = _read_parameter(line, pos, params)
    elif c in "+-" and nxt and not (nxt.isdigit() or nxt == "."):
        value, pos = read_real_value(line, pos + 1, params)
        if c == "-":
            value = -value
    elif "a" <= c <= "z":
        value, pos = _read_unary(line, pos, params)
    else:
        match = _NUMBER.match(line, pos)
        text = match.group()
        if not _VALID_NUMBER.match(text):
            shown = text or line[pos:pos + 1]
            raise GCodeError(f"bad number format {shown!r}")
        value, pos = float(text), match.end()
    if math.isnan(value):
        raise GCodeError("calculation resulted in 'not a number'")
    if math.isinf(value):
        raise GCodeError("calculation resulted in 'infinity'")
    return value, pos


def read_integer_value(line: str, pos: int, params: Parameters, what: str) -> tuple[int, int]:
    """Read a value that must lie within 1e-4 of an integer (LinuxCNC's read_integer_value)."""
    value, pos = read_real_value(line, pos, params)
    return as_integer(value, what), pos


def as_integer(value: float, what: str) -> int:
    low = math.floor(value)
    if value - low > 1.0 - INTEGER_SLACK:
        return int(math.ceil(value))
    if value - low > INTEGER_SLACK:
        raise GCodeError(f"{what} must be an integer, got {value:g}")
    return int(low)


def _read_expression(line: str, pos: int, params: Parameters) -> tuple[float, int]:
    """`[v1 op v2 op ... vn]` evaluated with LinuxCNC's precedences, left to right."""
    pos += 1  # "["
    values: list[float] = []
    operators: list[str] = []
    while True:
        value, pos = read_real_value(line, pos, params)
        values.append(value)
        operator, pos = _read_binary_operator(line, pos)
        precedence = _BINARY_PRECEDENCE[operator]
        while operators and precedence <= _BINARY_PRECEDENCE[operators[-1]]:
            right = values.pop()
            values[-1] = _apply_binary(values[-1], operators.pop(), right)
        if operator == "]":
            return values[0], pos
        operators.append(operator)


def _read_binary_operator(line: str, pos: int) -> tuple[str, int]:
    if pos >= len(line):
        raise GCodeError("unclosed expression: ']' is missing")
    c = line[pos]
    if c == "*":
        if line.startswith("**", pos):
            return "**", pos + 2
        return "*", pos + 1
    if c in "+-/]":
        return c, pos + 1
    for name in _WORD_OPERATORS:
        if line.startswith(name, pos):
            return name, pos + len(name)
    raise GCodeError(f"unknown operator at {line[pos:pos + 6]!r}")


def _apply_binary(left: float, operator: str, right: float) -> float:
    if operator == "+":
        return left + right
    if operator == "-":
        return left - right
    if operator == "*":
        return left * right
    if operator == "/":
        if right == 0.0:
            raise GCodeError("attempt to divide by zero")
        return left / right
    if operator == "mod":  # C's fmod: NaN for a zero divisor, caught where the value is read
        try:
            result = math.fmod(left, right)
        except ValueError:
            return math.nan
        return result + abs(right) if result < 0.0 else result
    if operator == "**":
        if left < 0.0 and math.floor(right) != right:
            raise GCodeError("attempt to raise a negative number to a non-integer power")
        try:
            return math.pow(left, right)
        except (OverflowError, ValueError):  # overflow, or 0 to a negative power: C's pow gives +-inf
            odd = math.isfinite(right) and right == math.floor(right) and right % 2 == 1
            return -math.inf if (left < 0.0 or (left == 0.0 and math.copysign(1, left) < 0)) and odd else math.inf
    if operator == "and":
        return 0.0 if (left == 0.0 or right == 0.0) else 1.0
    if operator == "or":
        return 1.0 if (left != 0.0 or right != 0.0) else 0.0
    if operator == "xor":
        return 1.0 if ((left == 0.0) != (right == 0.0)) else 0.0
    if operator == "eq":
        return 1.0 if abs(left - right) < TOLERANCE_EQUAL else 0.0
    if operator == "ne":
        return 1.0 if abs(left - right) >= TOLERANCE_EQUAL else 0.0
    if operator == "gt":
        return 1.0 if left > right else 0.0
    if operator == "ge":
        return 1.0 if left >= right else 0.0
    if operator == "lt":
        return 1.0 if left < right else 0.0
    if operator == "le":
        return 1.0 if left <= right else 0.0
    raise AssertionError(operator)  # pragma: no cover - table and dispatcher agree


def _read_unary(line: str, pos: int, params: Parameters) -> tuple[float, int]:
    for name in _UNARY_NAMES:
        if line.startswith(name, pos) and line.startswith("[", pos + len(name)):
            break
    else:
        raise GCodeError(f"unknown word {line[pos:pos + 6]!r} where a value or function was expected")
    pos += len(name)
    if name == "exists":
        return _read_exists(line, pos, params)
    argument, pos = _read_expression(line, pos, params)
    if name == "atan":
        if not line.startswith("/[", pos):
            raise GCodeError("ATAN needs two arguments: ATAN[y]/[x]")
        x, pos = _read_expression(line, pos + 1, params)
        return math.degrees(math.atan2(argument, x)), pos
    return _apply_unary(name, argument), pos


def _apply_unary(name: str, x: float) -> float:
    # The argument of a function is a bracket LinuxCNC does not check: a NaN or infinite argument
    # gives a NaN or infinite result (caught by the caller), except EXP[-inf] = 0.
    if not math.isfinite(x):
        return math.exp(x) if name == "exp" else math.nan
    if name == "abs":
        return abs(x)
    if name in ("acos", "asin"):
        if not -1.0 <= x <= 1.0:
            raise GCodeError(f"argument to {name.upper()} out of range: {x:g}")
        return math.degrees(math.acos(x) if name == "acos" else math.asin(x))
    if name == "cos":
        return math.cos(math.radians(x))
    if name == "sin":
        return math.sin(math.radians(x))
    if name == "tan":
        return math.tan(math.radians(x))
    if name == "exp":
        try:
            return math.exp(x)
        except OverflowError:
            raise GCodeError("calculation resulted in 'infinity'") from None
    if name == "fix":
        return float(math.floor(x))
    if name == "fup":
        return float(math.ceil(x))
    if name == "ln":
        if x <= 0.0:
            raise GCodeError(f"zero or negative argument to LN: {x:g}")
        return math.log(x)
    if name == "round":
        return float(math.trunc(x + (-0.5 if x < 0.0 else 0.5)))
    if name == "sqrt":
        if x < 0.0:
            raise GCodeError(f"negative argument to SQRT: {x:g}")
        return math.sqrt(x)
    raise AssertionError(name)  # pragma: no cover


def _read_exists(line: str, pos: int, params: Parameters) -> tuple[float, int]:
    """`EXISTS[#<name>]` (or a numbered parameter): 1.0 if it can be read, else 0.0."""
    if not line.startswith("[#", pos):
        raise GCodeError("EXISTS needs a parameter: EXISTS[#<name>]")
    pos += 2
    if line.startswith("<", pos):
        name, pos = _read_name(line, pos)
        key: int | str = name
    else:
        key, pos = read_integer_value(line, pos, params, "parameter number")
    if not line.startswith("]", pos):
        raise GCodeError("']' expected after the parameter in EXISTS")
    return (1.0 if params.exists(key) else 0.0), pos + 1


def _read_name(line: str, pos: int) -> tuple[str, int]:
    """`<name>` starting at `line[pos] == '<'`; returns the name and the position after `>`."""
    end = line.find(">", pos + 1)
    if end < 0:
        raise GCodeError("named parameter not terminated: '>' is missing")
    return line[pos + 1:end], end + 1


def _read_parameter(line: str, pos: int, params: Parameters) -> tuple[float, int]:
    """`#12`, `##2`, `#[1+1]`, `#<name>`."""
    pos += 1  # "#"
    if line.startswith("<", pos):
        name, pos = _read_name(line, pos)
        return params.read_named(name), pos
    index, pos = read_integer_value(line, pos, params, "parameter number")
    return params.read_numbered(index), pos


def read_parameter_setting(line: str, pos: int, params: Parameters) -> int:
    """`#12=value` or `#<name>=value` at `line[pos] == '#'`: buffers the assignment, returns the new position."""
    pos += 1
    if line.startswith("<", pos):
        name, pos = _read_name(line, pos)
        params.declare(name)
        key: int | str = name
    else:
        key, pos = read_integer_value(line, pos, params, "parameter number")
        _check_numbered(key)
    if not line.startswith("=", pos):
        raise GCodeError("equal sign missing in parameter setting")
    value, pos = read_real_value(line, pos + 1, params)
    params.assign(key, value)
    return pos


def read_expression(line: str, pos: int, params: Parameters) -> tuple[float, int]:
    """A `[...]` expression at `line[pos] == '['` (as after `if`, `while`, `call`, `return`), checked."""
    value, pos = _read_expression(line, pos, params)
    if math.isnan(value):
        raise GCodeError("calculation resulted in 'not a number'")
    if math.isinf(value):
        raise GCodeError("calculation resulted in 'infinity'")
    return value, pos


# ---------------------------------------------------------------------------------------------
# compiling: the same readers, producing functions of the parameters instead of values
# ---------------------------------------------------------------------------------------------
# A line executed more than once (the body of a loop or a subroutine) is compiled once into
# closures `f(params) -> float` that evaluate exactly what the readers above evaluate, in the same
# order and with the same checks. A compiler raises GCodeError wherever the reader would on every
# run (a syntax error); the caller then keeps reading that line directly, so that its errors come
# in the reader's order.
_INF = math.inf


def _checked(fn):
    def value(params):
        result = fn(params)
        if result != result:
            raise GCodeError("calculation resulted in 'not a number'")
        if result == _INF or result == -_INF:
            raise GCodeError("calculation resulted in 'infinity'")
        return result
    return value


def compile_real_value(line: str, pos: int):
    """(function of the parameters, new position) for the value at `line[pos]` (see read_real_value)."""
    if pos >= len(line):
        raise GCodeError("a value is missing at the end of the line")
    c = line[pos]
    nxt = line[pos + 1] if pos + 1 < len(line) else ""
    if c == "[":
        fn, pos = _compile_expression(line, pos)
        return _checked(fn), pos
    if c == "#":
        return _compile_parameter(line, pos)  # stored values are always finite
    if c in "+-" and nxt and not (nxt.isdigit() or nxt == "."):
        inner, pos = compile_real_value(line, pos + 1)
        if c == "+":
            return inner, pos
        return (lambda params: -inner(params)), pos
    if "a" <= c <= "z":
        fn, pos = _compile_unary(line, pos)
        return _checked(fn), pos
    match = _NUMBER.match(line, pos)
    text = match.group()
    if not _VALID_NUMBER.match(text):
        shown = text or line[pos:pos + 1]
        raise GCodeError(f"bad number format {shown!r}")
    value = float(text)
    if not math.isfinite(value):
        raise GCodeError("calculation resulted in 'infinity'")
    return (lambda params: value), match.end()


def compile_integer_value(line: str, pos: int, what: str):
    fn, pos = compile_real_value(line, pos)
    return (lambda params: as_integer(fn(params), what)), pos


def compile_expression(line: str, pos: int):
    """A `[...]` at `line[pos]`, as `read_expression` reads it."""
    fn, pos = _compile_expression(line, pos)
    return _checked(fn), pos


def _binary(left, operator: str, right):
    if operator == "+":
        return lambda params: left(params) + right(params)
    if operator == "-":
        return lambda params: left(params) - right(params)
    if operator == "*":
        return lambda params: left(params) * right(params)
    if operator == "/":
        def divide(params):
            a = left(params)
            b = right(params)
            if b == 0.0:
                raise GCodeError("attempt to divide by zero")
            return a / b
        return divide
    if operator == "lt":
        return lambda params: 1.0 if left(params) < right(params) else 0.0
    if operator == "gt":
        return lambda params: 1.0 if left(params) > right(params) else 0.0
    if operator == "le":
        return lambda params: 1.0 if left(params) <= right(params) else 0.0
    if operator == "ge":
        return lambda params: 1.0 if left(params) >= right(params) else 0.0
    return lambda params: _apply_binary(left(params), operator, right(params))


def _compile_expression(line: str, pos: int):
    pos += 1  # "["
    values: list = []
    operators: list[str] = []
    while True:
        fn, pos = compile_real_value(line, pos)
        values.append(fn)
        operator, pos = _read_binary_operator(line, pos)
        precedence = _BINARY_PRECEDENCE[operator]
        while operators and precedence <= _BINARY_PRECEDENCE[operators[-1]]:
            right = values.pop()
            values[-1] = _binary(values[-1], operators.pop(), right)
        if operator == "]":
            return values[0], pos
        operators.append(operator)


def _compile_unary(line: str, pos: int):
    for name in _UNARY_NAMES:
        if line.startswith(name, pos) and line.startswith("[", pos + len(name)):
            break
    else:
        raise GCodeError(f"unknown word {line[pos:pos + 6]!r} where a value or function was expected")
    pos += len(name)
    if name == "exists":
        if not line.startswith("[#", pos):
            raise GCodeError("EXISTS needs a parameter: EXISTS[#<name>]")
        pos += 2
        if line.startswith("<", pos):
            key, pos = _read_name(line, pos)
            key_fn = lambda params: key  # noqa: E731
        else:
            key_fn, pos = compile_integer_value(line, pos, "parameter number")
        if not line.startswith("]", pos):
            raise GCodeError("']' expected after the parameter in EXISTS")
        return (lambda params: 1.0 if params.exists(key_fn(params)) else 0.0), pos + 1
    argument, pos = _compile_expression(line, pos)
    if name == "atan":
        if not line.startswith("/[", pos):
            raise GCodeError("ATAN needs two arguments: ATAN[y]/[x]")
        x, pos = _compile_expression(line, pos + 1)
        return (lambda params: math.degrees(math.atan2(argument(params), x(params)))), pos
    return (lambda params: _apply_unary(name, argument(params))), pos


def _compile_parameter(line: str, pos: int):
    pos += 1  # "#"
    if line.startswith("<", pos):
        name, pos = _read_name(line, pos)
        return (lambda params: params.read_named(name)), pos
    match = _DIGITS.match(line, pos)
    if match is not None:
        index = int(match.group())
        if 0 < index < 5001:
            return (lambda params: params.numbered.get(index, 0.0)), match.end()
        return (lambda params: params.read_numbered(index)), match.end()
    index_fn, pos = compile_integer_value(line, pos, "parameter number")
    return (lambda params: params.read_numbered(index_fn(params))), pos


def compile_parameter_setting(line: str, pos: int):
    """`#12=value` / `#<name>=value`: (step, new position); `step(params)` does what
    read_parameter_setting does."""
    pos += 1
    if line.startswith("<", pos):
        name, pos = _read_name(line, pos)
        if not line.startswith("=", pos):
            raise GCodeError("equal sign missing in parameter setting")
        value_fn, pos = compile_real_value(line, pos + 1)

        def set_named(params):
            params.declare(name)
            params.assign(name, value_fn(params))
        return set_named, pos
    key_fn, pos = compile_integer_value(line, pos, "parameter number")
    if not line.startswith("=", pos):
        raise GCodeError("equal sign missing in parameter setting")
    value_fn, pos = compile_real_value(line, pos + 1)

    def set_numbered(params):
        key = key_fn(params)
        _check_numbered(key)
        params.assign(key, value_fn(params))
    return set_numbered, pos
