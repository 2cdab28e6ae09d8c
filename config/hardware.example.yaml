# flyanchor hardware registry (validated by flyanchor.hardware.config.HardwareConfig).
# Check it with:   flyanchor check-hardware config/hardware.example.yaml
# Every mapping is strict: an unknown or misspelt key is an error naming the file, the field and the value.
#
# Frames: CubiX's body frame is "cubix" (origin at the cube's centre, z up when CubiX stands upright).
# Poses are T_cubix_<thing>: xyz [m] plus exactly one of quat_xyzw (scipy order x, y, z, w; unit norm)
# or rpy_deg (roll, pitch, yaw [deg], extrinsic x-y-z).

# Flying anchors: Tello EDU in station mode (joined to the robot's access point with the SDK's
# `ap SSID PASSWORD` command), each reached by its own fixed IPv4 address (reserve it in the DHCP server).
drones:
  - name: anchor0
    address: 192.168.50.11
    helipad: 0               # index into helipads below: where it takes off and lands
    winch_exit: exit_top_0   # its wire leaves CubiX here (winches.exits)
  - name: anchor1
    address: 192.168.50.12
    helipad: 1
    winch_exit: exit_top_1

# RealSense D455 on the pan-tilt head (depth z16 + colour rgb8, aligned to the colour grid).
camera:
  serial: "213522250000"     # from `rs-enumerate-devices`; null = the only RealSense connected
  width: 848                 # [px]
  height: 480                # [px]
  fps: 30                    # [Hz]
  align_to: color            # color | depth
  T_cubix_camera:            # colour optical frame (x right, y down, z forward) at zero pan/tilt
    xyz: [0.0, 0.0, 0.32]
    rpy_deg: [-90.0, 0.0, -90.0]   # optical z along CubiX +x, optical y down

# Helipads, unfolded, T_cubix_helipad (z up out of the pad; the drone's odom frame starts here).
helipads:
  - {xyz: [0.05, 0.30, 0.10], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}
  - {xyz: [-0.05, 0.30, 0.10], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}
  - {xyz: [0.05, -0.30, 0.10], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}
  - {xyz: [-0.05, -0.30, 0.10], quat_xyzw: [0.0, 0.0, 0.0, 1.0]}

# CubiX's winches. backend: cubix needs a driver registered as the 'cubix' winch back-end
# (flyanchor.hardware.winch.register_winch_backend or the 'flyanchor.winch_backends' entry point);
# none ships with flyanchor because CubiX's module protocol is not public (see flyanchor/hardware/README.md).
# backend: none = a run without winches.
winches:
  backend: cubix
  exits:                     # exit points [m; cubix]
    - {name: exit_top_0, xyz: [0.12, 0.12, 0.15]}
    - {name: exit_top_1, xyz: [-0.12, 0.12, 0.15]}
    - {name: exit_top_2, xyz: [0.12, -0.12, 0.15]}
    - {name: exit_top_3, xyz: [-0.12, -0.12, 0.15]}

# --- used by `flyanchor run --hardware` only (check-hardware ignores them) ---------------------------
# Pan-tilt head of the D455: pan about CubiX z, then tilt about the panned -y axis (positive = up), both
# through pivot_xyz. CubiX's head protocol is not public: backend names a driver registered with
# flyanchor.hardware.backends.register_device_backend("head", NAME, factory) or the
# 'flyanchor.head_backends' entry point; none ships with flyanchor (see flyanchor/hardware/README.md).
head:
  backend: cubix
  pivot_xyz: [0.0, 0.0, 0.32]      # pan/tilt axes intersection [m; cubix]
  pan_limits_deg: [-170, 170]      # [deg]
  tilt_limits_deg: [-30, 80]       # [deg]

# Helipads: manual = the operator unfolds them by hand before confirming (nothing is actuated);
# any other name is a registered 'helipad_drive' back-end.
helipad_drive:
  backend: manual

# CubiX's pose in the world: static = CubiX stands still at T_world_cubix (valid until it moves, i.e.
# before the drive phase; the geofence is in this world frame); any other name is a registered
# 'pose_source' back-end (a V-SLAM camera such as the paper's T265).
pose_source:
  backend: static
  T_world_cubix: {xyz: [0.0, 0.0, 0.2], rpy_deg: [0.0, 0.0, 0.0]}

limits:
  battery_min_pct: 30        # take-off refused below this [%]
  geofence_world:            # drones must stay inside [m; world]; leaving it lands everything
    min_xyz: [-3.0, -3.0, 0.0]
    max_xyz: [3.0, 3.0, 2.5]
  max_horizontal_speed_mps: 0.8
  max_vertical_speed_mps: 0.4
  max_yaw_rate_deg_s: 45
  winch:                     # software limits, at most CubiX's hardware limits
    max_tension_n: 180       # [N]; a reading above it holds the winch
    max_length_m: 5.3        # [m]
    max_speed_mps: 0.242     # [m/s]

network:
  state_port: 8890           # the drones send their state here (SDK default)
  rc_rate_hz: 20             # rc stream while flying [Hz], >= 10
  deadman_s: 1.0             # no command from the controller this long: the link lands the drone [s]
  command_timeout_s: 3.0
  retries: 2
  connect_timeout_s: 3.0
