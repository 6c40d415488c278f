# The paper's cell: a Kinova Gen3 Lite with the eye-to-hand RealSense D435 colour camera
# and the 20 cm ArUco plate (the numbers and their sources are in docs/scene.md). Every value below equals
# the MJCF's own, so this cell compiles to exactly the scene `sj.load_scene()` gives.
# Units: metres, radians, pixels. Poses are [x, y, z, rx, ry, rz], R = Rz Ry Rx.
name: gen3_lite
mjcf: ../assets/gen3_lite_scene.xml
site: tool_frame
camera:
  name: realsense
  pose: [0.3, -1.0, 0.2, -1.5707963267948966, 0.0, 0.0]   # optical frame in the base
  intrinsics: [614.0474, 614.0447, 320.4499, 244.8173]    # fx, fy, cx, cy
  resolution: [640, 480]
target:
  type: aruco
  dictionary: DICT_4X4_50
  id: 1
  size: 0.2                                               # marker side, border to border
  pose: [0.0, -0.05, 0.0, -1.5707963267948966, 0.0, 0.0]  # marker frame M in the tool frame E
home: [0.0, -0.28, 1.309, 0.0, -1.047, 0.0]                # MoveIt "home"
ranges:
  # Initial poses of the tool frame E in the base (paper IV-F1).
  episode:
    low: [0.2, -0.2, 0.2, -0.3490658503988659, 2.792526803190927, -0.3490658503988659]
    high: [0.3, 0.2, 0.3, 0.3490658503988659, 3.490658503988659, 0.3490658503988659]
  # Wider box for rendered datasets and distillation.
  data:
    low: [0.2, -0.2, 0.1, -0.7853981633974483, 2.443460952792061, -0.7853981633974483]
    high: [0.4, 0.2, 0.3, 0.7853981633974483, 3.839724354387525, 0.7853981633974483]
# steps: {t: 0.01, r: 0.0349}   # omitted: each estimator family's paper step sizes
