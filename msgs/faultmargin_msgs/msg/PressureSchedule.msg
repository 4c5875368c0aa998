# A proposed stepwise schedule of the boundary pressure P^b, from faultmargin's planner.
# Pressures are EXCESS pore pressure above the scene's hydrostatic reference, in Pa.
# Step times are seconds after start_time.
std_msgs/Header header
builtin_interfaces/Time start_time
# Values of `action`.
string ACTION_RAISE="raise"
string ACTION_HOLD="hold"
string ACTION_REDUCE="reduce"
string ACTION_STOP="stop"
string action                # one of the ACTION_* values
float64[] step_times_s
float64[] step_pressures_pa
float64 equivalent_rate_pa_s
float64 max_pressure_pa
float64 max_rate_pa_s
float64 min_margin_pa
