# A UR5e (from UR's published DH parameters, assets/ur5e_scene.xml) with a 2-finger tool and a
# 16 cm ArUco plate, watched by an Azure Kinect DK colour camera (nominal intrinsics at
# 1280x720, not a unit's calibration) standing 1.45 m in front of the base, 0.55 m up,
# looking back at the workspace 16.7 deg down. Units: metres, radians, pixels; poses are
# [x, y, z, rx, ry, rz] with R = Rz Ry Rx. See docs/cell.md for the schema.
name: ur5e
mjcf: ../assets/ur5e_scene.xml
site: tool_frame
camera:
  name: azure_kinect
  pose: [1.45, 0.0, 0.55, -1.8622533128380665, 0.0, 1.5707963267948966]
  intrinsics: [605.0, 605.0, 638.5, 366.5]
  resolution: [1280, 720]
target:
  type: aruco
  dictionary: DICT_4X4_50
  id: 1
  size: 0.16
  pose: [-0.055, 0.0, -0.05, 1.5707963267948966, 0.0, 1.5707963267948966]
home: [2.8409, -1.6798, 1.9652, -1.8561, -1.5708, 1.2701]
ranges:
  episode:
    low: [0.35, -0.15, 0.15, -0.3490658503988659, 2.792526803190927, -0.3490658503988659]
    high: [0.55, 0.15, 0.30, 0.3490658503988659, 3.490658503988659, 0.3490658503988659]
  data:
    low: [0.30, -0.25, 0.10, -0.7853981633974483, 2.443460952792061, -0.7853981633974483]
    high: [0.60, 0.25, 0.35, 0.7853981633974483, 3.839724354387525, 0.7853981633974483]
