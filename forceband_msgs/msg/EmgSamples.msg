# A block of consecutive sEMG samples from one acquisition board.
std_msgs/Header header        # stamp: acquisition time of the first sample of the block
float32 sample_rate           # Hz
uint64 first_sample_index     # index of the block's first sample since the stream started; gaps mean dropped samples
string[] channel_names        # e.g. EPB, ED, EPL, EI, FDP, FDS, FCR, FPL (paper appendix A)
uint32 num_samples
float32[] data                # num_samples x len(channel_names), row-major, microvolts
