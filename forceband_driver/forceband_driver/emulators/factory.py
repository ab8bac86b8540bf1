"""Builds the emulators from the synthetic subject, so the CLI, the demo, the tests and the
benchmark all wire them the same way. The same user/seed in all three emulators makes EMG, IMU
and forces come from one simulated person; a shared epoch makes them sample the same instants."""
from forceband_driver.emulators.pty_device import Faults

KINDS = ("cyton", "imu", "fsr")


def subject_stream(user: int, seed: int, layout: str = "anatomical"):
    from forceband_driver.subject import SubjectStream, UserProfile

    return SubjectStream(UserProfile.from_seed(user, seed=seed), layout=layout, seed=seed)


def make_emulator(kind: str, link, user: int = 0, seed: int = 0, daisy: bool = False,
                  faults: Faults = None, epoch_ns: int = None, record_times: bool = False,
                  calibration_file=None, lead_off_channels=()):
    """An emulator of `kind` (not started) whose pty appears at `link` once started."""
    common = dict(faults=faults, seed=seed, epoch_ns=epoch_ns, record_times=record_times)
    if kind == "cyton":
        from forceband_driver.emulators.cyton import CytonEmulator, StackedSource

        source = subject_stream(user, seed)
        if daisy:
            source = StackedSource(source, subject_stream(user, seed, layout="even"))
        return CytonEmulator(link, source, daisy=daisy, lead_off_channels=lead_off_channels, **common)
    if kind == "imu":
        from forceband_driver.emulators.mcu import ImuEmulator

        return ImuEmulator(link, subject_stream(user, seed), **common)
    if kind == "fsr":
        from forceband_driver.emulators.mcu import FsrEmulator
        from forceband_driver.fsr.calibration import FsrCalibration
        from forceband_driver.ros_common import config_file

        calibration = FsrCalibration.from_yaml(calibration_file or config_file("forceband_driver", "fsr_calibration"))
        return FsrEmulator(link, subject_stream(user, seed), calibration, **common)
    raise ValueError(f"unknown device {kind!r}: choose one of {KINDS}")
