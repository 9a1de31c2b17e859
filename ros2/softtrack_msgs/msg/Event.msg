# Something that happened in a trial, on /softtrack/events: `start`, `stop` (it ran to its
# end), or the kind of the fault that ended it (`out_of_range`, `sensor`, `actuator`,
# `storage`, `interrupted`, ...) with its message.

# Trial time in seconds, exact.
float64 time_s
string kind
string message
