"""Constants shared across layers: physics (simulator, controllers, white-box models) and the hard
limits and shaper kinds that both the control design and the controller-file loader check against."""

#: standard gravity [m/s^2]
GRAVITY = 9.80665

#: the largest acceleration [m/s^2] and acceleration rate [m/s^3] any vehicle or file may ask for
ACCEL_ABS_MAX = 15.0
RATE_LIMIT_MAX = 500.0

#: the input-shaper kinds control.shaper.design builds (their impulse amplitudes are non-negative)
SHAPER_KINDS = ("zv", "zvd", "two-mode")

#: the front end's signals: per input (an acceleration setpoint [m/s^2]) its velocity output and
#: velocity reference (numpy-free here, so the MAVLink front end's --help loads no numpy)
VELOCITY_OF = {"an_sp": ("vn", "vn_sp"), "ae_sp": ("ve", "ve_sp")}

#: the smoothers of `smooth` (smoothing.smooth) and the columns the thesis smooths as states, and as
#: inputs (sharp-edged acceleration setpoints); numpy-free here, so `smooth --help` loads no numpy
SMOOTHERS = ("loess", "gaussian", "sgolay", "none")
SMOOTHED_STATES = ("vn", "ve", "vd", "swing_n", "swing_e")
SMOOTHED_INPUTS = ("an_sp", "ae_sp", "ad_sp")
