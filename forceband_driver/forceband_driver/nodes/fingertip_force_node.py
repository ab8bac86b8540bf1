"""fingertip_force_node: five fingertip FSRs -> forceband_msgs/FingerForces on
/forceband/fingertip_force, newtons through the per-sensor calibration YAML.
Parameters: config/fingertip_force_node.yaml."""
import array
import sys

import numpy as np
from forceband_msgs.msg import FingerForces

from forceband_driver.fsr.calibration import FsrCalibration
from forceband_driver.mcu import framing
from forceband_driver.mcu.session import McuSession
from forceband_driver.nodes.driver_node import DriverNode, main_for
from forceband_driver.ros_common import STREAM_QOS, ParameterError, ParameterSpec, config_file
from forceband_driver.schema import FRAME_FINGERTIPS, TOPIC_FINGERTIP_FORCE
from forceband_driver.stream import BlockAssembler


class FingertipForceNode(DriverNode):
    default_name = "fingertip_force_node"
    device_name = "FSR board"

    def __init__(self, **kwargs):
        super().__init__(self.default_name, **kwargs)

    def device_parameters(self):
        return (
            ParameterSpec("calibration_file", "", "per-sensor ADC -> N table (YAML); '' = the packaged "
                          "config/fsr_calibration.yaml"),
            ParameterSpec("block_size", 10, "samples per FingerForces message", lambda v: 1 <= v <= 1000,
                          "block_size must be 1..1000 samples"),
        )

    def make_session(self, on_runs):
        path = self.param("calibration_file") or config_file("forceband_driver", "fsr_calibration")
        try:
            self.calibration = FsrCalibration.from_yaml(path)
        except ValueError as error:
            raise ParameterError(f"parameter calibration_file={self.param('calibration_file')!r} rejected: "
                                 f"{error}") from None
        return McuSession(framing.FSR_DEVICE, framing.FSR_PAYLOAD, self.calibration.to_newtons, on_runs)

    def make_publishers(self):
        self._assembler = BlockAssembler(self.param("block_size"), self.session.sample_rate)
        self._publisher = self.create_lifecycle_publisher(FingerForces, TOPIC_FINGERTIP_FORCE, STREAM_QOS)

    def destroy_publishers(self):
        self.destroy_lifecycle_publisher(self._publisher)

    def publish_runs(self, runs):
        for run in runs:
            for block in self._assembler.add(run):
                message = FingerForces()
                message.header.stamp.sec, message.header.stamp.nanosec = divmod(block.first_stamp_ns, 1_000_000_000)
                message.header.frame_id = FRAME_FINGERTIPS
                message.sample_rate = float(self.session.sample_rate)
                message.first_sample_index = block.first_index
                message.num_samples = block.num_samples
                message.force = array.array("f", block.values.astype(np.float32).tobytes())
                self._publisher.publish(message)

    def device_diagnostics(self):
        return [("calibration", "ok", "per-sensor ADC -> N tables loaded",
                 {"sensor_ids": ",".join(self.calibration.sensor_ids)})]


def main(args=None):
    return main_for(FingertipForceNode, args)


if __name__ == "__main__":
    sys.exit(main())
