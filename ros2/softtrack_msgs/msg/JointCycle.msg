# One driven joint in one control cycle, an element of softtrack_msgs/Cycle.

# The reference trajectory at this cycle.
float64 reference_rad
float64 reference_velocity_rad_per_s
float64 reference_acceleration_rad_per_s2
# The pump command sent, after saturation to the joint's PWM range, in percent.
float64 command_percent
# The controller's command before saturation; it differs from command_percent exactly when
# the command saturated.
float64 command_unsaturated_percent
# The controller's feedforward (nominal input) part, in percent.
float64 feedforward_percent
# The true joint state where the backend knows it (Cycle.truth_known).
float64 true_rad
float64 true_velocity_rad_per_s
