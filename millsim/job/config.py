"""Job files: a YAML job read into a frozen `Job` tree, validated against a declared schema.

    job = load_job("configs/demo.yaml")
    job.tools[1]            # millsim.milling.cutter.Cutter
    job.toolpath            # absolute path of the G-code program
    parse_program(job.toolpath, **job.program_options())

Schema (every key not marked required is optional; the defaults are shown)::

    stock:                                  # required: exactly one of box / mesh
      box: {min: [0, 0, -20], max: [60, 40, 0]}   # mm, work coordinates, min < max on every axis
      mesh: stock.stl                       # a closed mesh file (STL / OBJ / PLY)
    tools:                                  # required, at least one; keys: tool numbers >= 1
      1:                                    # (`1`, `"1"` or `"T1"`)
        type: ball                          # required: flat | ball | bull (aliases: millsim.milling.cutter)
        diameter: 6                         # required, mm, > 0
        length: 30                          # required, mm, > 0: top of the cutter above its tip
        corner_radius: 1                    # bull only (a ball's is diameter / 2, a flat's 0)
        segments: 32                        # or chord_tolerance: 0.01 (mm); neither: 32 segments
    toolpath: ../toolpaths/example.ngc      # required: the G-code program
    machine:
      start: [0, 0, 0]                      # where the tool tip starts, work (G54) frame;
                                            # default: machine zero, as LinuxCNC starts
                                            # (= (0, 0, 0) unless work_offsets moves G54)
      arc_tolerance: 0.01                   # mm, > 0: largest chord deviation of arcs
      home: [0, 0, 50]                      # machine position of G28's home;
                                            # default: where the tool starts (start + G54 offset)
      work_offsets: {G54: [0, 0, 0]}        # G54 .. G59.3 offsets from machine zero, mm
      tool_table: {1: 0.0}                  # G43 H length offsets, mm; when given, T words must
                                            # name tools in it; default: any tool, offset 0
      subroutine_path: [subs]               # folders (relative to the job file) searched in order
                                            # for name.ngc by `o<name> call`; the program's own
                                            # folder is searched after them
      max_iterations: 10000000              # integer >= 1: executed G-code lines (loops count
                                            # every pass) after which the program is stopped
    simulation:
      max_cuts: null                        # integer >= 1: stop after this many cuts
      simplify_tolerance: 1.0e-6            # mm, >= 0: how far cleanup may move the surface
      checkpoint_every: 500                 # integer >= 0: cuts between checkpoints (0: none)
      checkpoint_min_seconds: 10            # s, >= 0: and at least this long since the last one
      strict: false                         # run the invariant checker after every cut
      max_triangles: 20000000               # integer >= 1: stop with an error beyond this
    output:
      dir: out/<job file name without .yaml>
      frames_every: 100                     # integer >= 0: a frame every N cuts (0: no frames)
      image_size: [800, 600]                # frame width and height in pixels, 16 .. 8192

Rules: unknown keys are errors (naming the key), so are duplicate keys, wrong types (`true` is
not a number, `6.0` is not an integer) and missing required keys. Relative paths resolve against
the folder of the job file, never the working directory, so a job runs the same from anywhere.

Every error is a `ConfigError` whose message names the file and the key path, as in
``job.yaml: tools.1.diameter: must be > 0, got -6``; YAML syntax errors name the file and the line
(``job.yaml:7: ...``, with `ConfigError.file` = ``"job.yaml:7"``).

The file is read with a `yaml.SafeLoader` subclass (safe: no Python objects are ever built) that
differs from `yaml.safe_load` in two ways only: floats are resolved as YAML 1.2 writes them
(`1e-6` is a number, not the string PyYAML's YAML 1.1 rules make of it), and duplicate keys are
rejected instead of silently keeping the last one.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Mapping

import yaml

from millsim.errors import ConfigError, InputError
from millsim.milling.cutter import Cutter

__all__ = ["Job", "Stock", "Machine", "SimulationOptions", "OutputOptions", "load_job",
           "WORK_OFFSET_NAMES", "FrozenDict", "display_path"]

Vec3 = tuple[float, float, float]


class FrozenDict(dict):
    """A read-only, hashable, picklable dict: the mappings of a `Job` (a frozen tree)."""

    def _readonly(self, *args, **kwargs):
        raise TypeError("a job's mappings are read-only (use dataclasses.replace to derive a job)")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _readonly
    __ior__ = _readonly

    def __hash__(self):
        return hash(frozenset(self.items()))

    def __reduce__(self):
        return (type(self), (dict(self),))

    def __repr__(self):
        return f"FrozenDict({dict.__repr__(self)})"

#: Work coordinate systems a job may offset (LinuxCNC's; the same list as millsim.toolpath).
WORK_OFFSET_NAMES = ("G54", "G55", "G56", "G57", "G58", "G59", "G59.1", "G59.2", "G59.3")

_MAX_IMAGE_SIDE = 8192
_MIN_IMAGE_SIDE = 16


# ---------------------------------------------------------------------------------------- the tree
@dataclass(frozen=True)
class Stock:
    """The raw workpiece: a box (`box_min`, `box_max`) or a closed mesh file (`mesh`)."""

    box_min: Vec3 | None = None
    box_max: Vec3 | None = None
    mesh: str | None = None          # absolute path
    file: str | None = None          # the job file, for messages

    @property
    def is_box(self) -> bool:
        return self.mesh is None

    def build(self):
        """The stock as a `millsim.geometry.mesh.Mesh` (loads the file for a mesh stock).

        Raises ConfigError naming `stock.mesh` when the file cannot be read as a mesh.
        """
        from millsim.geometry.mesh import Mesh

        if self.is_box:
            return Mesh.box(self.box_min, self.box_max)
        try:
            mesh = Mesh.load(self.mesh)
        except InputError as exc:
            raise ConfigError(str(exc), self.file, "stock.mesh") from exc
        if mesh.is_empty:
            raise ConfigError(f"{self.mesh}: the mesh has no triangles", self.file, "stock.mesh")
        from millsim.engine.inputs import as_mesh, validate

        # the workpiece trusts its stock: check here what every cut relies on
        try:
            validate(as_mesh(mesh, display_path(self.mesh)), display_path(self.mesh))
        except InputError as exc:
            raise ConfigError(str(exc), self.file, "stock.mesh") from exc
        if not mesh.volume > 0:
            raise ConfigError(f"{display_path(self.mesh)}: the faces point inward (volume "
                              f"{mesh.volume:.6g}); flip them", self.file, "stock.mesh")
        return mesh


@dataclass(frozen=True)
class Machine:
    """Machine state the G-code interpreter starts from (see the module docstring)."""

    start: Vec3 | None = None
    arc_tolerance: float = 0.01
    home: Vec3 | None = None
    work_offsets: Mapping[str, Vec3] = field(default_factory=FrozenDict)
    tool_table: Mapping[int, float] | None = None
    subroutine_path: tuple[str, ...] = ()    # absolute folders
    max_iterations: int = 10_000_000

    @property
    def start_position(self) -> Vec3:
        """Where the tool starts, work (G54) frame: `start`, else machine zero."""
        if self.start is not None:
            return self.start
        g54 = self.work_offsets.get("G54", (0.0, 0.0, 0.0))
        return (-g54[0] + 0.0, -g54[1] + 0.0, -g54[2] + 0.0)

    @property
    def home_position(self) -> Vec3:
        """G28's home, machine coordinates: `home`, else the start position in machine coordinates."""
        if self.home is not None:
            return self.home
        g54 = self.work_offsets.get("G54", (0.0, 0.0, 0.0))
        s = self.start_position
        return (s[0] + g54[0], s[1] + g54[1], s[2] + g54[2])


@dataclass(frozen=True)
class SimulationOptions:
    max_cuts: int | None = None
    simplify_tolerance: float = 1e-6
    checkpoint_every: int = 500
    checkpoint_min_seconds: float = 10.0
    strict: bool = False
    max_triangles: int = 20_000_000


@dataclass(frozen=True)
class OutputOptions:
    dir: str = ""                    # absolute path
    frames_every: int = 100
    image_size: tuple[int, int] = (800, 600)


@dataclass(frozen=True)
class Job:
    """A validated job. Paths are absolute; `file` is the job file as it was named (for messages).

    tools : {tool number: Cutter}, read-only mapping, in the order of the file
    """

    file: str
    stock: Stock
    tools: Mapping[int, Cutter]
    toolpath: str
    machine: Machine = field(default_factory=Machine)
    simulation: SimulationOptions = field(default_factory=SimulationOptions)
    output: OutputOptions = field(default_factory=OutputOptions)

    def program_options(self) -> dict[str, Any]:
        """Keyword arguments for `millsim.toolpath.parse_program(job.toolpath, **...)`."""
        m = self.machine
        return {
            "filename": display_path(self.toolpath),
            "start": m.start_position,
            "home": m.home_position,
            "work_offsets": dict(m.work_offsets),
            "tool_table": None if m.tool_table is None else dict(m.tool_table),
            "subroutine_path": list(m.subroutine_path),
            "max_iterations": m.max_iterations,
        }


def display_path(path: str) -> str:
    """`path` relative to the working directory when it lies below it, else as it is."""
    try:
        rel = os.path.relpath(path)
    except ValueError:  # another drive on Windows
        return path
    return path if rel.startswith(os.pardir) else rel


# ---------------------------------------------------------------------------------------- YAML
class _JobLoader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats and duplicate-key errors (see the module docstring)."""


_JobLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
for _first in list(_JobLoader.yaml_implicit_resolvers):
    _JobLoader.yaml_implicit_resolvers[_first] = [
        (tag, rx) for tag, rx in _JobLoader.yaml_implicit_resolvers[_first] if tag != "tag:yaml.org,2002:float"]
_JobLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def _construct_mapping_unique(loader, node, deep=False):
    seen = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "mapping keys must be plain values", key_node.start_mark) from None
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first given on line {seen[key] + 1})",
                key_node.start_mark)
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_JobLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping_unique)


def _read_yaml(path: str) -> Any:
    try:
        with open(path, "rb") as handle:
            data = handle.read()
    except FileNotFoundError:
        raise ConfigError("no such job file", path) from None
    except OSError as exc:
        raise ConfigError(f"cannot read the job file: {exc.strerror}", path) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text (byte {exc.start})", path) from None
    try:
        return yaml.load(text, Loader=_JobLoader)  # noqa: S506 - _JobLoader is a SafeLoader
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        message = " ".join(str(p) for p in (exc.context, exc.problem) if p) or "invalid YAML"
        if mark is None:
            raise ConfigError(f"YAML error: {message}", path) from None
        err = ConfigError(f"YAML error: {message} (column {mark.column + 1})", f"{path}:{mark.line + 1}")
        err.line = mark.line + 1
        raise err from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"YAML error: {exc}", path) from None


# ---------------------------------------------------------------------------------------- checks
class _Reader:
    """Type checks that raise ConfigError with the file and the key path."""

    def __init__(self, file: str, folder: str):
        self.file = file
        self.folder = folder

    def fail(self, key: str, message: str):
        raise ConfigError(message, self.file, key or None)

    def mapping(self, value, key: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"must be a mapping, got {_describe(value)}")
        for name in value:
            if name not in allowed:
                where = f"{key}.{name}" if key else str(name)
                self.fail(where, f"unknown key (allowed: {', '.join(allowed)})")
        for name in required:
            if name not in value:
                self.fail(f"{key}.{name}" if key else name, "required key is missing")
        return value

    def number(self, value, key: str, *, low=None, low_open=False, optional=False) -> float | None:
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {_describe(value)}")
        value = float(value)
        if not math.isfinite(value):
            self.fail(key, f"must be finite, got {value!r}")
        if low is not None and (value <= low if low_open else value < low):
            self.fail(key, f"must be {'>' if low_open else '>='} {low:g}, got {_g(value)}")
        return value

    def integer(self, value, key: str, *, low=None, high=None, optional=False) -> int | None:
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {_describe(value)}")
        if low is not None and value < low:
            self.fail(key, f"must be >= {low}, got {value}")
        if high is not None and value > high:
            self.fail(key, f"must be <= {high}, got {value}")
        return value

    def boolean(self, value, key: str) -> bool:
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {_describe(value)}")
        return value

    def vector(self, value, key: str, *, optional=False) -> Vec3 | None:
        if value is None and optional:
            return None
        if not isinstance(value, list) or len(value) != 3:
            self.fail(key, f"must be a list of three numbers [x, y, z], got {_describe(value)}")
        return tuple(self.number(v, f"{key}.{i}") + 0.0 for i, v in enumerate(value))

    def path(self, value, key: str, *, kind: str = "file", must_exist: bool = True) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"must be a path (a string), got {_describe(value)}")
        path = os.path.normpath(os.path.join(self.folder, os.path.expanduser(value)))
        if must_exist:
            if not os.path.exists(path):
                self.fail(key, f"no such {kind}: {value} (resolved to {display_path(path)})")
            if kind == "file" and not os.path.isfile(path):
                self.fail(key, f"not a file: {value}")
        return path


def _describe(value) -> str:
    if value is None:
        return "nothing (null)"
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, str):
        return f"the string {value!r}"
    return repr(value)


def _g(x: float) -> str:
    return repr(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


# ---------------------------------------------------------------------------------------- sections
_TOP_KEYS = ("stock", "tools", "toolpath", "machine", "simulation", "output")
_TOOL_KEYS = ("type", "diameter", "length", "corner_radius", "segments", "chord_tolerance")
_MACHINE_KEYS = ("start", "arc_tolerance", "home", "work_offsets", "tool_table", "subroutine_path",
                 "max_iterations")
_SIMULATION_KEYS = ("max_cuts", "simplify_tolerance", "checkpoint_every", "checkpoint_min_seconds", "strict",
                    "max_triangles")
_OUTPUT_KEYS = ("dir", "frames_every", "image_size")


def _stock(r: _Reader, value) -> Stock:
    section = r.mapping(value, "stock", ("box", "mesh"))
    if ("box" in section) == ("mesh" in section):
        r.fail("stock", "give exactly one of box or mesh")
    if "mesh" in section:
        return Stock(mesh=r.path(section["mesh"], "stock.mesh"), file=r.file)
    box = r.mapping(section["box"], "stock.box", ("min", "max"), ("min", "max"))
    lo = r.vector(box["min"], "stock.box.min")
    hi = r.vector(box["max"], "stock.box.max")
    bad = [axis for axis, a, b in zip("xyz", lo, hi) if not a < b]
    if bad:
        r.fail("stock.box", f"min must be < max on every axis, not on {', '.join(bad)} "
                            f"(min {list(lo)}, max {list(hi)})")
    return Stock(box_min=lo, box_max=hi, file=r.file)


def _tool_number(r: _Reader, key) -> int:
    number = None
    if isinstance(key, int) and not isinstance(key, bool):
        number = key
    elif isinstance(key, str) and re.fullmatch(r"[Tt]?[0-9]+", key.strip()):
        number = int(key.strip().lstrip("Tt"))
    if number is None or number < 1:
        r.fail(f"tools.{key}", "tool numbers must be integers >= 1 (as in T1)")
    return number


def _cutter(r: _Reader, key: str, value) -> Cutter:
    spec = r.mapping(value, key, _TOOL_KEYS, ("type", "diameter", "length"))
    if not isinstance(spec["type"], str):
        r.fail(f"{key}.type", f"must be flat, ball or bull, got {_describe(spec['type'])}")
    kwargs: dict[str, Any] = {"type": spec["type"]}
    kwargs["diameter"] = r.number(spec["diameter"], f"{key}.diameter", low=0, low_open=True)
    kwargs["length"] = r.number(spec["length"], f"{key}.length", low=0, low_open=True)
    if "corner_radius" in spec:
        kwargs["corner_radius"] = r.number(spec["corner_radius"], f"{key}.corner_radius", low=0)
    if spec.get("segments") is not None:
        kwargs["segments"] = r.integer(spec["segments"], f"{key}.segments", low=3)
    if spec.get("chord_tolerance") is not None:
        kwargs["chord_tolerance"] = r.number(spec["chord_tolerance"], f"{key}.chord_tolerance",
                                             low=0, low_open=True)
    if "segments" in kwargs and "chord_tolerance" in kwargs:
        r.fail(key, "give segments or chord_tolerance, not both")
    try:
        return Cutter(**kwargs)
    except InputError as exc:
        field_name, message = _split_field(str(exc))
        r.fail(f"{key}.{field_name}" if field_name else key, message)


def _split_field(message: str) -> tuple[str | None, str]:
    """'diameter must be positive, got -1.0' -> ('diameter', 'must be positive, got -1.0')."""
    first, _, rest = message.partition(" ")
    if first in _TOOL_KEYS and not rest.startswith("and "):
        return first, rest
    return None, message


def _tools(r: _Reader, value) -> Mapping[int, Cutter]:
    if not isinstance(value, dict):
        r.fail("tools", f"must be a mapping of tool number to tool, got {_describe(value)}")
    if not value:
        r.fail("tools", "at least one tool is needed")
    tools: dict[int, Cutter] = {}
    for key, spec in value.items():
        number = _tool_number(r, key)
        if number in tools:
            r.fail(f"tools.{key}", f"tool {number} is given twice")
        tools[number] = _cutter(r, f"tools.{key}", spec)
    return FrozenDict(tools)


def _machine(r: _Reader, value) -> Machine:
    if value is None:
        return Machine()
    m = r.mapping(value, "machine", _MACHINE_KEYS)
    offsets: dict[str, Vec3] = {}
    if m.get("work_offsets") is not None:
        table = m["work_offsets"]
        if not isinstance(table, dict):
            r.fail("machine.work_offsets", f"must be a mapping like {{G54: [0, 0, 0]}}, got {_describe(table)}")
        for name, vec in table.items():
            canonical = str(name).strip().upper()
            if canonical not in WORK_OFFSET_NAMES:
                r.fail(f"machine.work_offsets.{name}", f"unknown key (allowed: {', '.join(WORK_OFFSET_NAMES)})")
            if canonical in offsets:
                r.fail(f"machine.work_offsets.{name}", f"{canonical} is given twice")
            offsets[canonical] = r.vector(vec, f"machine.work_offsets.{name}")
    tool_table = None
    if m.get("tool_table") is not None:
        table = m["tool_table"]
        if not isinstance(table, dict):
            r.fail("machine.tool_table", f"must be a mapping like {{1: 0.0}}, got {_describe(table)}")
        tool_table = {}
        for key, length in table.items():
            if isinstance(key, str) and re.fullmatch(r"[Tt]?[0-9]+", key.strip()):
                number = int(key.strip().lstrip("Tt"))
            elif isinstance(key, int) and not isinstance(key, bool) and key >= 0:
                number = key
            else:
                r.fail(f"machine.tool_table.{key}", "tool numbers must be integers >= 0")
            tool_table[number] = r.number(length, f"machine.tool_table.{key}")
        tool_table = FrozenDict(tool_table)
    arc_tolerance = 0.01
    if m.get("arc_tolerance") is not None:
        arc_tolerance = r.number(m["arc_tolerance"], "machine.arc_tolerance", low=0, low_open=True)
    folders: list[str] = []
    if m.get("subroutine_path") is not None:
        path_list = m["subroutine_path"]
        if isinstance(path_list, str):
            path_list = [path_list]
        if not isinstance(path_list, list):
            r.fail("machine.subroutine_path", f"must be a list of folders, got {_describe(path_list)}")
        for i, folder in enumerate(path_list):
            key = f"machine.subroutine_path.{i}"
            path = r.path(folder, key, kind="folder")
            if not os.path.isdir(path):
                r.fail(key, f"not a folder: {folder}")
            folders.append(path)
    max_iterations = 10_000_000
    if m.get("max_iterations") is not None:
        max_iterations = r.integer(m["max_iterations"], "machine.max_iterations", low=1)
    return Machine(
        start=r.vector(m.get("start"), "machine.start", optional=True),
        arc_tolerance=arc_tolerance,
        home=r.vector(m.get("home"), "machine.home", optional=True),
        work_offsets=FrozenDict(offsets),
        tool_table=tool_table,
        subroutine_path=tuple(folders),
        max_iterations=max_iterations,
    )


def _simulation(r: _Reader, value) -> SimulationOptions:
    if value is None:
        return SimulationOptions()
    s = r.mapping(value, "simulation", _SIMULATION_KEYS)
    d = SimulationOptions()
    return SimulationOptions(
        max_cuts=r.integer(s.get("max_cuts"), "simulation.max_cuts", low=1, optional=True),
        simplify_tolerance=(d.simplify_tolerance if s.get("simplify_tolerance") is None else
                            r.number(s["simplify_tolerance"], "simulation.simplify_tolerance", low=0)),
        checkpoint_every=(d.checkpoint_every if s.get("checkpoint_every") is None else
                          r.integer(s["checkpoint_every"], "simulation.checkpoint_every", low=0)),
        checkpoint_min_seconds=(d.checkpoint_min_seconds if s.get("checkpoint_min_seconds") is None else
                                r.number(s["checkpoint_min_seconds"], "simulation.checkpoint_min_seconds",
                                         low=0)),
        strict=d.strict if s.get("strict") is None else r.boolean(s["strict"], "simulation.strict"),
        max_triangles=(d.max_triangles if s.get("max_triangles") is None else
                       r.integer(s["max_triangles"], "simulation.max_triangles", low=1)),
    )


def _output(r: _Reader, value, default_dir: str) -> OutputOptions:
    o = {} if value is None else r.mapping(value, "output", _OUTPUT_KEYS)
    d = OutputOptions()
    out_dir = default_dir
    if o.get("dir") is not None:
        out_dir = r.path(o["dir"], "output.dir", kind="folder", must_exist=False)
        if os.path.exists(out_dir) and not os.path.isdir(out_dir):
            r.fail("output.dir", f"exists and is not a folder: {o['dir']}")
    size = d.image_size
    if o.get("image_size") is not None:
        raw = o["image_size"]
        if not isinstance(raw, list) or len(raw) != 2:
            r.fail("output.image_size", f"must be [width, height] in pixels, got {_describe(raw)}")
        size = tuple(r.integer(v, f"output.image_size.{i}", low=_MIN_IMAGE_SIDE, high=_MAX_IMAGE_SIDE)
                     for i, v in enumerate(raw))
    frames_every = d.frames_every
    if o.get("frames_every") is not None:
        frames_every = r.integer(o["frames_every"], "output.frames_every", low=0)
    return OutputOptions(dir=out_dir, frames_every=frames_every, image_size=size)


# ---------------------------------------------------------------------------------------- API
def load_job(path) -> Job:
    """Read and validate a job file; raise ConfigError naming the file and the key path."""
    file = os.fspath(path)
    data = _read_yaml(file)
    folder = os.path.dirname(os.path.abspath(file))
    r = _Reader(file, folder)
    if data is None:
        r.fail("", "the job file is empty")
    top = r.mapping(data, "", _TOP_KEYS, ("stock", "tools", "toolpath"))
    stem = os.path.splitext(os.path.basename(file))[0] or "job"
    return Job(
        file=file,
        stock=_stock(r, top["stock"]),
        tools=_tools(r, top["tools"]),
        toolpath=r.path(top["toolpath"], "toolpath"),
        machine=_machine(r, top.get("machine")),
        simulation=_simulation(r, top.get("simulation")),
        output=_output(r, top.get("output"), os.path.join(folder, "out", stem)),
    )
