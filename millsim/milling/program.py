"""What a parsed program must be for a job before any cut is made (`check_program`)."""
from millsim.errors import GCodeError
from millsim.toolpath import arcs


def check_program(job, program) -> None:
    """What a parsed program must be for this job: it moves; every move's tool is one of the
    job's tools (a program that selects none uses the only one); no arc needs more than
    `arcs.MAX_CHORDS` chords at the job's arc tolerance.

    Raises GCodeError naming the program file and the first line at fault (for a program without
    moves: its end, or line 1 of an empty file).
    """
    if not program.moves:
        raise GCodeError("the program has no moves: nothing to simulate", program.filename,
                         program.end_line or 1)
    tolerance = job.machine.arc_tolerance
    for move in program.moves:
        if move.kind == "arc":
            count = arcs.chord_count(arcs.arc_geometry(move), tolerance)
            if count > arcs.MAX_CHORDS:
                raise GCodeError(arcs.too_many_chords(count, tolerance), program.filename, move.line)
    seen: set[int] = set()
    for move in program.moves:
        tool = move.effective_tool
        if tool in seen:
            continue
        seen.add(tool)
        if tool == 0:
            if len(job.tools) != 1:
                raise GCodeError(
                    f"the program moves before selecting a tool, and the job {job.file} has "
                    f"{len(job.tools)} tools ({', '.join(f'T{t}' for t in job.tools)}): select one with T.. M6",
                    program.filename, move.line)
        elif tool not in job.tools:
            raise GCodeError(f"tool T{tool} is not among the job's tools "
                             f"({', '.join(f'T{t}' for t in job.tools)}) in {job.file}",
                             program.filename, move.line)
