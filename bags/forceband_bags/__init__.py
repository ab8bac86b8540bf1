"""rosbag2 (MCAP) recording, replay and the dataset reader for ForceBand sessions; simulated datasets."""
