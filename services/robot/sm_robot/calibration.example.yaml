# Calibration of a real xArm7 + RGB-D camera setup (ROBOT_BACKEND=xarm, ROBOT_CALIBRATION_PATH=<this file>).
# Units: metres in the xArm base frame, except tcp_offset_mm (mm, deg) which is written to the controller as-is.
camera:
  # Intrinsics of the COLOUR stream at the resolution served (depth is aligned to it). Read them once from the SDK
  # (Orbbec: pipeline camera param rgb_intrinsic; RealSense: color profile .get_intrinsics()) or from a checkerboard.
  K: {fx: 605.0, fy: 605.0, cx: 320.0, cy: 240.0, width: 640, height: 480}
  # Camera-to-base transform (hand-eye calibration, e.g. an ArUco board held by the gripper). Camera frame is OpenCV
  # (x right, y down, z forward). This example: camera 1.1 m in front of the base, 0.62 m up, looking back and down.
  T_base_cam:
    matrix:
      - [0.0, 0.663035, -0.748588, 1.10]
      - [1.0, 0.0, 0.0, 0.0]
      - [0.0, -0.748588, -0.663035, 0.62]
      - [0.0, 0.0, 0.0, 1.0]
  serial: null        # pick a device by serial number when several are plugged in
  fps: 30
  depth_max_m: 3.0
arm:
  table_z: 0.0        # table surface in the base frame (touch the table with closed fingers, read z)
  # Flange -> grip point (between the finger pads). 172 mm is the xArm Gripper's TCP; null keeps the controller's.
  tcp_offset_mm: [0.0, 0.0, 172.0, 0.0, 0.0, 0.0]
  # Our grip frame (z = approach direction into the object) in the controller TCP frame. Identity when the TCP z axis
  # points out of the gripper, which is the xArm convention.
  grip_in_tcp_quat: [0.0, 0.0, 0.0, 1.0]
  home_position: [0.30, 0.0, 0.38]  # out of the camera's way between commands
  home_quat: [1.0, 0.0, 0.0, 0.0]   # gripper pointing down (roll = 180 deg)
  gripper_open_pulse: 850
  gripper_closed_pulse: 0
  gripper_open_width: 0.085
  grasp_min_width: 0.004
