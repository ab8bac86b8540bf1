"""The `forceband` subcommands end to end, as a user runs them (real processes, real bags)."""
import json
import os
import pathlib
import subprocess
import sys

FORCEBAND = pathlib.Path(sys.executable).parent / "forceband"


def _run(*args, timeout=240):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([str(FORCEBAND), *map(str, args)], capture_output=True, text=True, timeout=timeout, env=env)


def test_train_calibrate_evaluate_label_from_the_command_line(tiny_dataset, tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text("model: {d_model: 16, heads: 2, feedforward: 32, decoder_layers: 1}\n"
                      "training: {steps: 3, batch_size: 4, threads: 1}\n")
    pretrained = tmp_path / "pretrained.pt"
    result = _run("train", "--data", tiny_dataset, "--out", pretrained, "--config", config, "--exclude-user", "user01")
    assert result.returncode == 0, result.stderr
    assert "users user00" in result.stdout and pathlib.Path(str(pretrained) + ".log.csv").is_file()

    user_bags = tiny_dataset / "user01"
    calibrated = tmp_path / "user01.pt"
    result = _run("calibrate", "--model", pretrained, "--data", user_bags, "--out", calibrated, "--steps", "2",
                  "--threads", "1")
    assert result.returncode == 0, result.stderr
    assert "calibrated for user01" in result.stdout

    report = tmp_path / "report"
    result = _run("evaluate", "--model", calibrated, "--data", user_bags, "--report", report)
    assert result.returncode == 0, result.stderr
    assert "| thumb |" in result.stdout
    assert json.loads((report / "report.json").read_text())["users"] == ["user01"]

    demonstration = next(p.parent for p in sorted(user_bags.rglob("metadata.yaml")) if "calibration" not in str(p))
    result = _run("label", demonstration, tmp_path / "labeled", "--model", calibrated, "--quiet", "--threads", "1")
    assert result.returncode == 0, result.stderr
    assert "/forceband/finger_forces" in result.stdout


def test_user_errors_are_one_clear_line_and_exit_2(tiny_dataset, tmp_path):
    result = _run("train", "--data", tmp_path / "nowhere", "--out", tmp_path / "m.pt", "--baseline")
    assert result.returncode == 2
    assert "does not exist" in result.stderr and "Traceback" not in result.stderr
    result = _run("evaluate", "--model", tmp_path / "missing.pt", "--data", tiny_dataset)
    assert result.returncode == 2
    result = _run("label", tmp_path / "no_bag", tmp_path / "labeled", "--model", tmp_path / "missing.pt", "--quiet")
    assert result.returncode == 2
    assert "forceband train" in result.stderr and "Traceback" not in result.stderr


def test_training_runs_distributed_under_torchrun(tiny_dataset, tmp_path):
    """DistributedDataParallel with the gloo backend on two CPU processes, launched the documented way."""
    import socket

    from forceband_emg2force import checkpoint

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    config = tmp_path / "tiny.yaml"
    config.write_text("model: {d_model: 16, heads: 2, feedforward: 32, decoder_layers: 1}\n"
                      "training: {steps: 2, batch_size: 2, threads: 1}\n")
    out = tmp_path / "ddp.pt"
    result = subprocess.run(
        [str(FORCEBAND.parent / "torchrun"), "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
         "--master_port", str(port), str(FORCEBAND), "train", "--data", str(tiny_dataset), "--out", str(out),
         "--config", str(config)],
        capture_output=True, text=True, timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-3000:]
    model, state = checkpoint.load(out, with_training_state=True)
    assert state["step"] == 2 and model.kind == "emg2force"
