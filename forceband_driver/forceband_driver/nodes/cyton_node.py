"""cyton_node: OpenBCI Cyton (8 ch, or 16 with Daisy) -> forceband_msgs/EmgSamples on /forceband/emg.
Raw microvolts, no filtering. Parameters: config/cyton_node.yaml."""
import array
import sys

import numpy as np
from forceband_msgs.msg import EmgSamples

from forceband_driver.cyton import protocol
from forceband_driver.cyton.session import CytonSession
from forceband_driver.nodes.driver_node import DriverNode, main_for
from forceband_driver.ros_common import STREAM_QOS, ParameterError, ParameterSpec
from forceband_driver.schema import ANATOMICAL_CHANNELS, FRAME_EMG, TOPIC_EMG
from forceband_driver.stream import BlockAssembler

DAISY_DEFAULT_NAMES = ANATOMICAL_CHANNELS + tuple(f"CH{n}" for n in range(9, 17))
BOARD = protocol.CHANNELS_PER_BOARD


class CytonNode(DriverNode):
    default_name = "cyton_node"
    device_name = "Cyton"

    def __init__(self, **kwargs):
        super().__init__(self.default_name, **kwargs)

    def device_parameters(self):
        gains = sorted(protocol.GAIN_CODES)
        return (
            ParameterSpec("gain", protocol.DEFAULT_GAIN, "ADS1299 gain", lambda v: v in protocol.GAIN_CODES,
                          f"gain must be one of {gains}"),
            ParameterSpec("daisy", False, "Daisy module fitted: 16 channels at 125 Hz"),
            ParameterSpec("channel_names", [""], "names of channels 1..8 (1..16 with daisy); [''] = the "
                          "anatomical layout (and CH9..CH16)",
                          lambda v: len([n for n in v if n]) in (0, BOARD, 2 * BOARD),
                          f"give {BOARD} names ({2 * BOARD} with daisy) or [''] for the anatomical layout"),
            ParameterSpec("block_size", 10, "samples per EmgSamples message", lambda v: 1 <= v <= 1000,
                          "block_size must be 1..1000 samples"),
        )

    def channel_names(self):
        names = [name for name in self.param("channel_names") or () if name]
        if names:
            return names
        return list(DAISY_DEFAULT_NAMES if self.param("daisy") else ANATOMICAL_CHANNELS)

    def make_session(self, on_runs):
        """channel_names and daisy are checked together here, at configure, so either may be set first."""
        names = [name for name in self.param("channel_names") or () if name]
        expected = 2 * BOARD if self.param("daisy") else BOARD
        if names and len(names) != expected:
            raise ParameterError(f"channel_names has {len(names)} names but the board has {expected} channels "
                                 f"(daisy={self.param('daisy')}): give {expected} names or ['']")
        return CytonSession(self.param("gain"), self.param("daisy"), on_runs)

    def make_publishers(self):
        self._names = self.channel_names()
        self._assembler = BlockAssembler(self.param("block_size"), self.session.sample_rate)
        self._publisher = self.create_lifecycle_publisher(EmgSamples, TOPIC_EMG, STREAM_QOS)

    def destroy_publishers(self):
        self.destroy_lifecycle_publisher(self._publisher)

    def publish_runs(self, runs):
        for run in runs:
            for block in self._assembler.add(run):
                message = EmgSamples()
                message.header.stamp.sec, message.header.stamp.nanosec = divmod(block.first_stamp_ns, 1_000_000_000)
                message.header.frame_id = FRAME_EMG
                message.sample_rate = float(self.session.sample_rate)
                message.first_sample_index = block.first_index
                message.channel_names = self._names
                message.num_samples = block.num_samples
                message.data = array.array("f", block.values.astype(np.float32).tobytes())
                self._publisher.publish(message)

    def device_diagnostics(self):
        health = self.session.channel_health()
        if health is None:
            return [("channels", "warn", "no samples yet", {})]
        railed, flat = health
        names = self._names
        railed_names = [names[k] for k in range(len(names)) if railed[k]]
        flat_names = [names[k] for k in range(len(names)) if flat[k]]
        problems = []
        if railed_names:
            problems.append(f"railed: {', '.join(railed_names)} (electrode off or saturated: check contact, lower the gain)")
        if flat_names:
            problems.append(f"lead-off/flat: {', '.join(flat_names)} (no signal: check the lead)")
        return [("channels", "warn" if problems else "ok", "; ".join(problems) or "all channels live",
                 {"railed": ",".join(railed_names), "lead_off": ",".join(flat_names),
                  "gain": self.session.gain})]


def main(args=None):
    return main_for(CytonNode, args)


if __name__ == "__main__":
    sys.exit(main())
