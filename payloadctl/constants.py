"""Physical constants shared by the simulator, the controllers and the white-box models."""

#: standard gravity [m/s^2]
GRAVITY = 9.80665
