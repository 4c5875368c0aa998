# How far the fault is from failure, now and over the forecast horizon, under a schedule.
# Margin = P_c - min_x P(x): positive is stable. Pressures are EXCESS pore pressure, Pa.
# Times are seconds after header.stamp. A time or pressure is NaN where its flag says "none".
std_msgs/Header header
float64 margin_pa
float64 min_margin_pa
float64 horizon_s
bool fails_within_horizon
float64 t_fail_s
float64 p_fail_pa
bool shut_in_fails
float64 shut_in_t_fail_s
float64 shut_in_min_margin_pa
float64 fraction_above_threshold
float64 threshold_pa
string model
float64 error_bound_pa
float64 compute_time_s
