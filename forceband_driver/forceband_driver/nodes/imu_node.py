"""imu_node: ForceBand IMU board (accel + gyro) -> sensor_msgs/Imu on /forceband/imu, one message per
sample, orientation fused on the host (imu/fusion.py). Parameters: config/imu_node.yaml."""
import sys

from sensor_msgs.msg import Imu

from forceband_driver.imu.fusion import OrientationFilter
from forceband_driver.mcu import framing
from forceband_driver.mcu.session import McuSession, decode_imu
from forceband_driver.nodes.driver_node import DriverNode, main_for
from forceband_driver.ros_common import STREAM_QOS, ParameterSpec, non_empty
from forceband_driver.schema import FRAME_IMU, TOPIC_IMU


class ImuNode(DriverNode):
    default_name = "imu_node"
    device_name = "IMU board"

    def __init__(self, **kwargs):
        super().__init__(self.default_name, **kwargs)

    def device_parameters(self):
        return (ParameterSpec("frame_id", FRAME_IMU, "frame of the IMU on the band", non_empty,
                              f"frame_id must name the IMU's frame, e.g. {FRAME_IMU}"),)

    def make_session(self, on_runs):
        session = McuSession(framing.IMU_DEVICE, framing.IMU_PAYLOAD, decode_imu, on_runs)
        self._filter = OrientationFilter(session.sample_rate)
        return session

    def make_publishers(self):
        self._publisher = self.create_lifecycle_publisher(Imu, TOPIC_IMU, STREAM_QOS)

    def destroy_publishers(self):
        self.destroy_lifecycle_publisher(self._publisher)

    def publish_runs(self, runs):
        period_ns = 1e9 / self.session.sample_rate
        frame_id = self.param("frame_id")
        for run in runs:
            accel, gyro = run.values[:, :3], run.values[:, 3:]
            quaternions = self._filter.update(accel, gyro)
            for k in range(run.num_samples):
                message = Imu()
                stamp = run.first_stamp_ns + int(round(k * period_ns))
                message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                message.header.frame_id = frame_id
                w, x, y, z = quaternions[k].tolist()
                message.orientation.w, message.orientation.x, message.orientation.y, message.orientation.z = w, x, y, z
                (message.angular_velocity.x, message.angular_velocity.y,
                 message.angular_velocity.z) = gyro[k].tolist()
                (message.linear_acceleration.x, message.linear_acceleration.y,
                 message.linear_acceleration.z) = accel[k].tolist()
                self._publisher.publish(message)


def main(args=None):
    return main_for(ImuNode, args)


if __name__ == "__main__":
    sys.exit(main())
