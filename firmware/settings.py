"""A node's settings: defaults, the values a flash-time config may override, and the checks
CONFIG requests go through (out of range: E_OUT_OF_RANGE, old values kept).

Units: steps are the driver's (micro)steps, angles on the wire are binary angle units (BAU,
2**24 per turn). Defaults are for the reference build: 200-step motor at 8 microsteps (1600
steps per turn, 0.225 degree per step), a tracking sector of 36 steps (8.1 degrees) swept
at up to 2400 steps/s from a start speed of 1000 steps/s, which gives about 55 bearings/s in
TRACKING.
"""

from protocol.messages import BAU_PER_TURN

# Flash-time settings (node_config.py may override any of these by name).
DEFAULTS = {
    "speed": 2400,          # steps/s, top sweep speed                       (CONFIG "speed")
    "accel": 400000,        # steps/s^2                                      (CONFIG "accel")
    "start_speed": 1000,    # steps/s, speed the motor starts/stops/reverses at
    "sector_steps": 36,     # tracking sweep width, steps                    (CONFIG "sector")
    "thr": 0,               # fixed lobe threshold, counts; 0 = from noise    (CONFIG "thr")
    "lostk": 4,             # missed tracking sweeps before LOST             (CONFIG "lostk")
    "scan_margin": 24,      # steps a full sweep goes past half a turn each way
    "home_speed": 800,      # steps/s while homing
    "home_index": 0,        # position (steps) assigned at the home switch's edge
    "home_backoff": 0,      # steps to back off a pressed switch (0: a quarter turn)
    "home_travel": 0,       # steps to look for the switch (0: 1.25 turns)
    "home_settle_ms": 5,    # wait after each step of the fine approach (> the switch's bounce)
    "boot_ms": 200,         # BOOT state (status blink) before homing
    "auto_home": True,      # home by itself after BOOT (the host also sends HOME)
    "auto_scan": False,     # start SCANNING by itself after homing
    "hint_max_age_ms": 1000,  # a HINT's rate is used for this long
    "dir_invert": False,    # DIR sense: increasing steps must turn counter-clockwise
    "sat_level": 4087,      # counts: a reading at or above this is at the amplifier's rail
                            # (set it below the ADC's 4095 when the op-amp saturates lower)
}

# CONFIG limits (inclusive).
SPEED_RANGE = (50, 20000)
ACCEL_RANGE = (1000, 5000000)
THR_RANGE = (0, 4095)
LOSTK_RANGE = (1, 255)
MIN_SECTOR_STEPS = 8


def sector_bau(steps, spt):
    return steps * BAU_PER_TURN // spt


def check_config(cur, changes, spt):
    """Validate CONFIG changes against the current values.

    cur: dict with speed, accel, start_speed, sector (BAU), thr, lostk. changes: dict of
    the CONFIG fields present. Returns None if acceptable, else a short reason string.
    """
    from firmware.stepper import check_profile

    speed = changes.get("speed", cur["speed"])
    accel = changes.get("accel", cur["accel"])
    if not SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]:
        return "speed out of range"
    if not ACCEL_RANGE[0] <= accel <= ACCEL_RANGE[1]:
        return "accel out of range"
    start = cur["start_speed"]
    if speed < start:
        start = speed  # a top speed below the start speed: no ramp at all
    why = check_profile(speed, accel, start)
    if why is not None:
        return why
    if "sector" in changes:
        s = changes["sector"]
        if not sector_bau(MIN_SECTOR_STEPS, spt) <= s <= BAU_PER_TURN // 2:
            return "sector out of range"
    if "thr" in changes and not THR_RANGE[0] <= changes["thr"] <= THR_RANGE[1]:
        return "thr out of range"
    if "lostk" in changes and not LOSTK_RANGE[0] <= changes["lostk"] <= LOSTK_RANGE[1]:
        return "lostk out of range"
    return None


def merged(overrides):
    """DEFAULTS with overrides applied; unknown names raise ValueError (a typo in the
    node's config must not pass silently)."""
    out = {}
    for k in DEFAULTS:
        out[k] = DEFAULTS[k]
    if overrides:
        for k in overrides:
            if k not in DEFAULTS:
                raise ValueError("unknown setting %r" % k)
            out[k] = overrides[k]
    return out
