"""How much faster than real time the synthetic subject runs (one core). Goal: >= 200x for 8 channels.

Run: .venv/bin/python test/bench/bench_subject.py [--repeats 5]
Prints the median over repeats of simulated seconds per wall second for each case.
"""
import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from forceband_driver.schema import SAMPLE_RATE_HZ  # noqa: E402
from forceband_driver.subject import ACTIONS, SubjectStream, UserProfile, render_frame, simulate_session  # noqa: E402


def _x_real_time(run, simulated_s, repeats):
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        rates.append(simulated_s / (time.perf_counter() - start))
    return statistics.median(rates)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per case (median reported)")
    args = parser.parse_args()
    user = UserProfile.from_seed(0)

    for layout in ("anatomical", "even"):
        for action in ACTIONS:
            rate = _x_real_time(lambda: simulate_session(user, layout=layout, action=action, gesture="5_finger",
                                                         duration_s=60.0, seed=1), 60.0, args.repeats)
            print(f"simulate_session 60 s {layout:10s} {action:15s} {rate:8.0f}x real time")

    for block in (1, 25, 250, 2500):
        minutes = 0.5 if block == 1 else 2.0
        n = int(minutes * 60 * SAMPLE_RATE_HZ)

        def read_all():
            stream = SubjectStream(user, seed=0)
            for _ in range(n // block):
                stream.read(block)

        rate = _x_real_time(read_all, n / SAMPLE_RATE_HZ, args.repeats)
        print(f"SubjectStream.read({block:4d})  {minutes:4.1f} min           {rate:8.0f}x real time")

    session = simulate_session(user, action="pick_and_place", duration_s=10.0, seed=1)
    frames = 100
    start = time.perf_counter()
    for i in range(frames):
        render_frame(session, i * 25)
    print(f"render_frame 640x480                     {frames / (time.perf_counter() - start):8.0f} frames/s")


if __name__ == "__main__":
    main()
