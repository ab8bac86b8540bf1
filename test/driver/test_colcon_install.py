"""A colcon build of the workspace leaves every package's console_scripts where `ros2 run` looks:
install/<pkg>/lib/<pkg>/<executable>. forceband_msgs is already built into .venv by `make setup`,
so it is left out of this build (`--packages-ignore`; `--packages-skip` would make colcon-ros demand
install/forceband_msgs/share/forceband_msgs/package.sh, which a venv underlay does not have)."""
import json
import os
import pathlib
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

ROOT = pathlib.Path(__file__).resolve().parents[2]
VENV = pathlib.Path(sys.prefix)
READ_ENTRY_POINTS = ("import json, setuptools, distutils.core as core; "
                     "print(json.dumps(core.run_setup('setup.py', stop_after='init').entry_points or {}))")


def ament_python_packages():
    """{package name: folder} of every ament_python package in the workspace."""
    packages = {}
    for manifest in sorted(ROOT.glob("*/package.xml")):
        tree = ElementTree.parse(manifest)
        if tree.findtext("export/build_type") == "ament_python":
            packages[tree.findtext("name")] = manifest.parent
    return packages


def console_scripts(folder: pathlib.Path):
    """The console_scripts that folder/setup.py declares, read by setuptools itself."""
    output = subprocess.run([sys.executable, "-c", READ_ENTRY_POINTS], cwd=folder, capture_output=True,
                            text=True, check=True, timeout=60).stdout
    entry_points = json.loads(output.strip().splitlines()[-1])
    return [line.split("=")[0].strip() for line in entry_points.get("console_scripts", [])]


def test_colcon_build_installs_every_console_script(tmp_path):
    packages = ament_python_packages()
    assert "forceband_driver" in packages
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV))
    build = subprocess.run(
        [str(VENV / "bin" / "colcon"), "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(ROOT),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
         "--packages-ignore", "forceband_msgs", "--parallel-workers", "2"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    missing, checked = [], {}
    for package, folder in packages.items():
        checked[package] = console_scripts(folder)
        for script in checked[package]:
            executable = tmp_path / "install" / package / "lib" / package / script
            if not (executable.is_file() and os.access(executable, os.X_OK)):
                missing.append(str(executable.relative_to(tmp_path)))
    assert not missing, f"not installed: {missing}"
    assert {"cyton_node", "imu_node", "fingertip_force_node"} <= set(checked["forceband_driver"])
    config = tmp_path / "install" / "forceband_driver" / "share" / "forceband_driver" / "config"
    assert {"cyton_node.yaml", "imu_node.yaml", "fingertip_force_node.yaml"} <= {p.name for p in config.iterdir()}
