"""Kill a long run with SIGKILL at random moments, resume it, and compare with an uninterrupted run.

    python benchmarks/kill_resume.py [JOB.yaml] [--kills 4] [--seed 1] [--work DIR]

Default job: configs/finish_5000.yaml (5,000 cuts, a checkpoint every 250). The script runs the job
once uninterrupted (`millsim run JOB --no-render --out WORK/ref`), then again into WORK/killed,
sending SIGKILL to each attempt at a random moment after it has written its first checkpoint
(within the uninterrupted run's time divided by 2 (kills + 1), so the kills spread over the run)
and starting the next attempt with `--resume`. After the last kill the run is resumed to its
end. It prints whether final.ply and final.stl are identical byte for byte and stats.csv
identical apart from its `ms` column (the time each cut took), and exits 1 if anything differs.
"""
import argparse
import csv
import os
import random
import signal
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def millsim(job, out, resume=False):
    cmd = [sys.executable, "-m", "millsim", "run", job, "--no-render", "--out", out]
    return subprocess.Popen(cmd + (["--resume"] if resume else []), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def stats_without_ms(path):
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    drop = rows[0].index("ms")
    return [row[:drop] + row[drop + 1:] for row in rows]


def checkpoint_stamp(path):
    """What changes when a checkpoint is written (atomically, by a rename): None when there is none."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns


def same_bytes(a, b):
    with open(a, "rb") as fa, open(b, "rb") as fb:
        return fa.read() == fb.read()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("job", nargs="?", default=os.path.join(HERE, "..", "configs", "finish_5000.yaml"))
    ap.add_argument("--kills", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--work", default=os.path.join(HERE, "..", "out", "kill_resume"))
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    ref, killed = os.path.join(args.work, "ref"), os.path.join(args.work, "killed")

    t0 = time.perf_counter()
    done = millsim(args.job, ref)
    _, err = done.communicate()
    if done.returncode != 0:
        print(f"uninterrupted run failed (exit {done.returncode}): {err.strip()}")
        return 1
    t_ref = time.perf_counter() - t0
    print(f"uninterrupted: {t_ref:.0f} s")

    t0 = time.perf_counter()
    checkpoint = os.path.join(killed, "checkpoint.npz")
    if os.path.exists(checkpoint):
        os.remove(checkpoint)
    for k in range(args.kills):
        proc = millsim(args.job, killed, resume=os.path.exists(checkpoint))
        start = time.perf_counter()
        before = checkpoint_stamp(checkpoint)
        # each attempt is killed only once it has written a checkpoint of its own, at a random
        # moment after it: a kill during the start-up (interpreter, imports, the program's
        # parsing) would only repeat it, and the resume would not be tested
        while proc.poll() is None and checkpoint_stamp(checkpoint) == before:
            time.sleep(0.01)
        wait = rng.uniform(0.0, 1.0) * t_ref / (2 * (args.kills + 1))
        try:
            proc.wait(timeout=wait)
            print(f"attempt {k + 1} ended by itself (exit {proc.returncode}) before its kill")
            break
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            print(f"kill {k + 1}: SIGKILL {time.perf_counter() - start:.1f} s into the attempt, "
                  f"{wait:.2f} s after its first checkpoint")
    proc = millsim(args.job, killed, resume=os.path.exists(checkpoint))
    _, err = proc.communicate()
    if proc.returncode != 0:
        print(f"resumed run failed (exit {proc.returncode}): {err.strip()}")
        return 1
    print(f"with kills and resumes: {time.perf_counter() - t0:.0f} s")

    same = {
        "final.ply": same_bytes(os.path.join(ref, "final.ply"), os.path.join(killed, "final.ply")),
        "final.stl": same_bytes(os.path.join(ref, "final.stl"), os.path.join(killed, "final.stl")),
        "stats.csv without ms": stats_without_ms(os.path.join(ref, "stats.csv"))
        == stats_without_ms(os.path.join(killed, "stats.csv")),
    }
    for name, ok in same.items():
        print(f"{name:24} {'identical' if ok else 'DIFFERENT'}")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
