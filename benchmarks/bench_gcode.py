"""G-code interpreter benchmark: reading a large plain program, and running a long loop.

Prints a small table, each figure the best of --rounds runs (default 3) in this process:

* parse_program on a real program (default ../shared/gcode/bear.nc, 15,163 lines, no O-words):
  the reading path every CAM program takes;
* a while loop executing 1,000,000 lines (three lines per pass: `while`, an assignment and
  `endwhile`), the O-word executor's speed;
* a subroutine called 100,000 times from a loop (about 600,000 executed lines, 100,000 moves),
  calls, arguments and moves together.

    python benchmarks/bench_gcode.py [PROGRAM] [--rounds R]
"""
import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from millsim.toolpath import parse_program  # noqa: E402

DEFAULT_PROGRAM = os.path.join(os.path.dirname(ROOT), "shared", "gcode", "bear.nc")

# 1 + 3 * 333,333 + 1 = 1,000,001 executed lines (the last `while` test fails and skips once more).
LOOP = "#1=0\no1 while [#1 lt 333333]\n#1=[#1+1]\no1 endwhile\nM2\n"
CALLS = ("o<step> sub\n  G1 X[#1 MOD 50] Y[#2]\no<step> endsub\nF600\n#1=0\n"
         "o1 while [#1 lt 100000]\n  o<step> call [#1] [#1 / 1000]\n  #1=[#1+1]\no1 endwhile\nM2\n")


def best_of(rounds: int, source) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(rounds):
        start = time.perf_counter()
        result = parse_program(source)
        best = min(best, time.perf_counter() - start)
    return best, result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("program", nargs="?", default=DEFAULT_PROGRAM)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    rows = []
    if os.path.isfile(args.program):
        with open(args.program, "rb") as handle:
            lines = handle.read().count(b"\n")
        seconds, program = best_of(args.rounds, args.program)
        rows.append((f"parse {os.path.basename(args.program)} ({lines:,} lines)", seconds,
                     f"{len(program.moves):,} moves"))
    else:
        rows.append((f"parse {args.program}", None, "not found, skipped"))
    seconds, program = best_of(args.rounds, LOOP)
    rows.append(("while loop, 1,000,001 executed lines", seconds, f"{1_000_001 / seconds:,.0f} lines/s"))
    seconds, program = best_of(args.rounds, CALLS)
    rows.append(("100,000 subroutine calls (600,000 lines)", seconds, f"{len(program.moves):,} moves"))
    width = max(len(name) for name, _, _ in rows)
    print(f"{'case':<{width}}  {'best s':>8}  note")
    for name, seconds, note in rows:
        shown = f"{seconds:8.3f}" if seconds is not None else f"{'-':>8}"
        print(f"{name:<{width}}  {shown}  {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
