# A block of consecutive per-finger force samples (measured or estimated).
std_msgs/Header header        # stamp: time of the first sample of the block
float32 sample_rate           # Hz
uint64 first_sample_index
uint32 num_samples
float32[] force               # num_samples x 5 (thumb, index, middle, ring, pinky), newtons, row-major
