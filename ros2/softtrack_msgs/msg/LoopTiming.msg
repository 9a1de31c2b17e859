# How one cycle of a real-time loop kept time, on /softtrack/loop (real-time backends only).

# Time since the previous sample, in seconds.
float64 period_s
# From the sample to the command going out, in seconds.
float64 compute_s
# Sensor samples skipped (the loop fell behind) before this one.
uint32 missed
# The period was over 1.5 loop periods.
bool overrun
