"""Point the PyPI ROS wheels' exported CMake targets at this environment's Python and numpy headers.

The wheels were built under /opt/python/cp311-cp311 and their *Export.cmake files name include
directories of that machine, which makes CMake's generate step fail for any package that depends on
them (forceband_msgs).  The rewrite is exact, idempotent and limited to those two directories.
"""
import pathlib
import sys
import sysconfig

import numpy

BUILD_MACHINE_PREFIX = "/opt/python/cp311-cp311"
REPLACEMENTS = {
    f"{BUILD_MACHINE_PREFIX}/include/python3.11": sysconfig.get_paths()["include"],
    f"{BUILD_MACHINE_PREFIX}/lib/python3.11/site-packages/numpy/_core/include": numpy.get_include(),
}


def main() -> int:
    share = pathlib.Path(sys.prefix) / "share"
    fixed = 0
    for export_file in share.glob("*/cmake/*Export*.cmake"):
        text = export_file.read_text()
        if BUILD_MACHINE_PREFIX not in text:
            continue
        for stale, real in REPLACEMENTS.items():
            text = text.replace(stale, real)
        export_file.write_text(text)
        fixed += 1
    for real in REPLACEMENTS.values():
        if not pathlib.Path(real).is_dir():
            print(f"error: expected header directory {real} is missing", file=sys.stderr)
            return 1
    print(f"fix_ros_cmake_exports: rewrote {fixed} CMake export file(s) under {share}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
