# One control cycle of every driven joint, on /softtrack/cycle. The measured angles of the
# same cycle are on /joint_states, in the same order as `joints` here.

# The sample's trial time in seconds, exact; the message's log time is this rounded to the ns.
float64 time_s
# Whether true_rad and true_velocity_rad_per_s hold the true state: only a simulated backend
# knows it; on a real rig they are 0.
bool truth_known
softtrack_msgs/JointCycle[] joints
