# One audited decision of the advisor. header.stamp is the stamp of the measurement that
# triggered it (never the wall clock), so a replay of the same inputs gives the same bytes.
# For the same reason the forecast's compute_time_s is 0 here; the live value is published on
# the forecast topic.
std_msgs/Header header
uint64 sequence
# Values of `action`.
string ACTION_RAISE="raise"
string ACTION_HOLD="hold"
string ACTION_REDUCE="reduce"
string ACTION_STOP="stop"
string action                # one of the ACTION_* values
PressureSchedule schedule
FailureForecast forecast
uint8[32] inputs_sha256
uint8[32] previous_sha256
string reason
