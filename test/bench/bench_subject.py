"""How much faster than real time the synthetic subject runs (one core). Goal: >= 200x for 8 channels.

Run: .venv/bin/python test/bench/bench_subject.py [--repeats 5] [--layouts]
Prints the median over repeats of simulated seconds per wall second for each case. --layouts also fits a
ridge decoder (log sEMG envelopes + IMU -> finger forces) per user on 10 stream minutes and tests it on 5
others, for both layouts: the even layout should decode worse (paper section 5.1: 18 % higher MAE).
"""
import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from forceband_driver.schema import SAMPLE_RATE_HZ  # noqa: E402
from forceband_driver.subject import ACTIONS, SubjectStream, UserProfile, render_frame, simulate_session  # noqa: E402


def _x_real_time(run, simulated_s, repeats):
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        rates.append(simulated_s / (time.perf_counter() - start))
    return statistics.median(rates)


def _decoder_mae(layout, users=5):
    """Per-finger test MAE (N) of a ridge decoder, averaged over users."""
    from scipy import signal

    fs = SAMPLE_RATE_HZ
    band = signal.butter(4, [20, 120], "bandpass", fs=fs, output="sos")
    smooth = signal.butter(2, 4, fs=fs, output="sos")

    def features(s):
        x = signal.sosfiltfilt(band, s.emg_uv.astype(float), axis=0)
        for hum in (60.0, 120.0):
            b, a = signal.iirnotch(hum, 20, fs=fs)
            x = signal.filtfilt(b, a, x, axis=0)
        envelope = np.log1p(np.maximum(signal.sosfiltfilt(smooth, x**2, axis=0), 0.0))
        f = np.column_stack([envelope, envelope**2, s.orientation_wxyz, s.accel_mps2 / 9.81, np.ones(len(s))])
        return f[::5], s.force_n[::5]

    errors = []
    for index in range(users):
        user = UserProfile.from_seed(index)
        x_train, y_train = features(SubjectStream(user, layout=layout, seed=100 + index).read(int(600 * fs)))
        x_test, y_test = features(SubjectStream(user, layout=layout, seed=200 + index).read(int(300 * fs)))
        weights = np.linalg.solve(x_train.T @ x_train + 0.1 * np.eye(x_train.shape[1]), x_train.T @ y_train)
        errors.append(np.abs(np.maximum(x_test @ weights, 0.0) - y_test).mean(0))
    return np.mean(errors, axis=0)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per case (median reported)")
    parser.add_argument("--layouts", action="store_true", help="also compare how well each layout decodes force")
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

    if args.layouts:
        maes = {layout: _decoder_mae(layout) for layout in ("anatomical", "even")}
        for layout, mae in maes.items():
            print(f"ridge decoder MAE {layout:10s} per finger {np.round(mae, 3)} mean {mae.mean():.3f} N")
        print(f"even / anatomical mean MAE: {maes['even'].mean() / maes['anatomical'].mean():.2f}")


if __name__ == "__main__":
    main()
