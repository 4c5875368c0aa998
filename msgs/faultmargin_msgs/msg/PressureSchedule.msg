# A proposed stepwise schedule of the boundary pressure P^b, from faultmargin's planner.
# Pressures are EXCESS pore pressure above the scene's hydrostatic reference, in Pa.
# Step times are seconds after start_time.
std_msgs/Header header
builtin_interfaces/Time start_time
string action                # "raise", "hold", "reduce" or "stop"
float64[] step_times_s
float64[] step_pressures_pa
float64 equivalent_rate_pa_s
float64 max_pressure_pa
float64 max_rate_pa_s
float64 min_margin_pa
