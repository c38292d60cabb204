"""PX4's flight modes as HEARTBEAT, vehicle_status and the simulated vehicle carry them."""

#: PX4 custom main modes and the AUTO sub mode LOITER (px4_custom_mode.h)
MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 3, 4, 6
SUB_AUTO_LOITER = 3


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode: main mode in byte 2, sub mode in byte 3."""
    return (main << 16) | (sub << 24)


POSCTL, OFFBOARD, LOITER = custom_mode(MAIN_POSCTL), custom_mode(MAIN_OFFBOARD), custom_mode(MAIN_AUTO, SUB_AUTO_LOITER)
MODE_NAMES = {POSCTL: "POSCTL", OFFBOARD: "OFFBOARD", LOITER: "AUTO.LOITER"}
#: HEARTBEAT base_mode as PX4 sets it: custom mode enabled, safety armed, and per mode
#: manual input + stabilize (POSCTL) or auto + guided + stabilize (AUTO, OFFBOARD)
BASE_MODE = {POSCTL: 1 | 128 | 64 | 16, OFFBOARD: 1 | 128 | 4 | 8 | 16, LOITER: 1 | 128 | 4 | 8 | 16}
NAV_STATE = {POSCTL: 2, OFFBOARD: 14, LOITER: 4}  # PX4 vehicle_status.nav_state of each mode
