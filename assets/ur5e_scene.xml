<!--
  Universal Robots UR5e (6-DoF) with a closed 2-finger gripper, a table, an eye-to-hand
  Azure Kinect DK colour camera and a 16 cm ArUco plate, built from primitive geoms. A second
  robot cell next to assets/gen3_lite_scene.xml, with the same conventions (frames, geom
  groups, names of the sites, the plate and the texture).

  Kinematics: UR's published standard DH parameters of the UR5e
    d     = [0.1625, 0, 0, 0.1333, 0.0997, 0.0996]
    a     = [0, -0.425, -0.3922, 0, 0, 0]
    alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]
  with frame_i = frame_{i-1} @ Rz(theta_i) @ Tz(d_i) @ Tx(a_i) @ Rx(alpha_i). Frame 0, the DH
  base frame, is the robot base R (the controller's "base" frame). UR's URDF base_link is
  NOT this frame: it differs from it by Rz(pi) (the URDF's "base" link is the DH frame).
  Joint i sits in a body whose frame is frame_{i-1} @ Rz(theta_i): the joint turns about the
  body's local z at its origin, and body i+1 sits at pos (a_i, 0, d_i) with orientation
  Rx(alpha_i) in body i. The flange (UR's tool0) is frame_6 = wrist_3_link @ Tz(d6).
  qpos0 = 0 is the DH zero (arm stretched along base -x). Joint limits: +-360 deg on every
  joint (UR5e datasheet). Inertials: UR's published link masses and centres of mass (DH
  page), moved into the body frames; inertia tensors are rough cylinder estimates.

  Geom groups: 0 arm and table (collision and visual), 1 gripper visual boxes,
  2 camera housing, 3 gripper collision capsule (not drawn by default), 4 ArUco plate.
  Arm collision geoms are capsules only, sized from the UR5e link envelopes (joint housings
  about 0.06 m radius at the base and shoulder, upper arm 0.054, forearm 0.045, wrists
  0.045 / 0.04). Lateral offsets along the shoulder-lift axis (the DH frame 1..3 z): upper
  arm tube at 0.125 m, forearm tube at 0.02 m, wrist 1 at d4 = 0.1333 m.
-->
<mujoco model="ur5e_eye_to_hand">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 0 1" damping="1" armature="0.01"
           range="-6.283185307179586 6.283185307179586"/>
    <geom contype="1" conaffinity="1" condim="3" rgba="0.75 0.75 0.78 1"/>
    <default class="gripper_visual">
      <geom type="box" contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3"
             width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="8 8" reflectance="0.05"/>
    <!-- The ArUco image (DICT_4X4_50 id 1) is drawn into this texture with cv2.aruco when
         squeeze_jax.render builds a renderer; the file ships no image. -->
    <texture name="aruco" type="2d" builtin="flat" rgb1="1 1 1" width="480" height="480"/>
    <material name="aruco" texture="aruco" specular="0" shininess="0"/>
  </asset>

  <worldbody>
    <light name="key" pos="1.0 -0.4 1.6" dir="-0.4 0.2 -1" diffuse="0.8 0.8 0.8"/>
    <!-- Table top at z = 0 (the robot base sits on it). -->
    <geom name="table" type="plane" size="1.8 1.8 0.01" material="table" group="0"/>

    <!-- Eye-to-hand camera in front of the robot: at (1.45, 0, 0.55) m in the base frame,
         looking at (0.45, 0, 0.25) (the middle of the episode box), i.e. along base -x and
         17 deg down. MuJoCo cameras look along their -z with +x right, +y up: right = base
         +y, up = (-0.287348, 0, 0.957826). Intrinsics: NOMINAL Azure Kinect DK colour camera
         numbers at 1280x720 (not a calibrated unit): fx = fy = 605.0, cx = 638.5, cy = 366.5
         (OpenCV convention: pixel centres at integer coordinates, y down), no distortion.
         MuJoCo's renderer puts the principal point at (W/2 - 0.5 - px, H/2 - 0.5 - py) in
         that convention for principalpixel (px, py) (measured: tests/test_render.py), hence
         px = 640 - 0.5 - 638.5 = 1.0, py = 360 - 0.5 - 366.5 = -7.0. sensorsize: nominal
         3.75 um effective pixels (1.25 um pixels, 3840x2160 scaled by 1/3); with focalpixel
         given it only sets MuJoCo's internal focal length, not K. -->
    <camera name="azure_kinect" pos="1.45 0 0.55" xyaxes="0 1 0 -0.287348 0 0.957826"
            resolution="1280 720" focalpixel="605.0 605.0" principalpixel="1.0 -7.0"
            sensorsize="0.0048 0.0027"/>
    <!-- Azure Kinect DK body, 103 x 126 x 39 mm, behind the lens (camera +z). -->
    <geom name="camera_housing" type="box" pos="1.468678 0 0.555603"
          xyaxes="0 1 0 -0.287348 0 0.957826" size="0.0515 0.063 0.0195"
          contype="0" conaffinity="0" group="2" rgba="0.2 0.2 0.22 1"/>

    <!-- Robot base R = DH frame 0 (see the header), on the table. -->
    <body name="base_link" pos="0 0 0">
      <inertial pos="0 0 0.04" mass="4.0" diaginertia="0.0061 0.0061 0.0056"/>
      <geom name="base_link" type="capsule" fromto="0 0 0.06 0 0 0.075" size="0.06"/>

      <body name="shoulder_link" pos="0 0 0">
        <inertial pos="0 -0.00193 0.13689" mass="3.761" diaginertia="0.0103 0.0103 0.0067"/>
        <joint name="shoulder_pan_joint"/>
        <geom name="shoulder_link" type="capsule" fromto="0 0 0.09 0 0 0.1625" size="0.06"/>

        <!-- DH 1: d1 = 0.1625, alpha1 = pi/2. -->
        <body name="upper_arm_link" pos="0 0 0.1625" euler="1.5707963267948966 0 0">
          <inertial pos="-0.2125 0 0.11336" mass="8.058" diaginertia="0.0151 0.1339 0.1339"/>
          <joint name="shoulder_lift_joint"/>
          <geom name="shoulder_lift_housing" type="capsule" fromto="0 0 0.05 0 0 0.125"
                size="0.06"/>
          <geom name="upper_arm_link" type="capsule" fromto="0 0 0.125 -0.425 0 0.125"
                size="0.054"/>

          <!-- DH 2: a2 = -0.425. -->
          <body name="forearm_link" pos="-0.425 0 0">
            <inertial pos="-0.2422 0 0.0265" mass="2.846" diaginertia="0.0041 0.0393 0.0393"/>
            <joint name="elbow_joint"/>
            <geom name="elbow_housing" type="capsule" fromto="0 0 0.02 0 0 0.1" size="0.05"/>
            <geom name="forearm_link" type="capsule" fromto="0 0 0.02 -0.3922 0 0.02"
                  size="0.045"/>

            <!-- DH 3: a3 = -0.3922. -->
            <body name="wrist_1_link" pos="-0.3922 0 0">
              <inertial pos="0 -0.01634 0.1315" mass="1.37" diaginertia="0.0021 0.0021 0.0014"/>
              <joint name="wrist_1_joint"/>
              <geom name="wrist_1_link" type="capsule" fromto="0 0 0.02 0 0 0.1333"
                    size="0.045"/>

              <!-- DH 4: d4 = 0.1333, alpha4 = pi/2. -->
              <body name="wrist_2_link" pos="0 0 0.1333" euler="1.5707963267948966 0 0">
                <inertial pos="0 0.01634 0.0979" mass="1.3" diaginertia="0.0020 0.0020 0.0013"/>
                <joint name="wrist_2_joint"/>
                <geom name="wrist_2_link" type="capsule" fromto="0 0 0 0 0 0.055"
                      size="0.045"/>

                <!-- DH 5: d5 = 0.0997, alpha5 = -pi/2. -->
                <body name="wrist_3_link" pos="0 0 0.0997" euler="-1.5707963267948966 0 0">
                  <inertial pos="0 0 0.14" mass="1.265" diaginertia="0.0040 0.0040 0.0012"/>
                  <joint name="wrist_3_joint"/>
                  <geom name="wrist_3_link" type="capsule" fromto="0 0 -0.03 0 0 0.0846"
                        size="0.04"/>
                  <!-- DH 6: d6 = 0.0996: the flange (UR tool0), z out of the flange. -->
                  <site name="flange" pos="0 0 0.0996" size="0.005" rgba="0 0 1 1"/>
                  <!-- Closed 2-finger gripper on the flange (boxes, fingers along flange y):
                       base 70 x 90 x 70 mm, two 24 x 28 x 90 mm fingers to 0.16 m. -->
                  <geom name="gripper_base" class="gripper_visual" pos="0 0 0.1346"
                        size="0.035 0.045 0.035"/>
                  <geom name="finger_left" class="gripper_visual" pos="0 0.022 0.2146"
                        size="0.012 0.014 0.045" rgba="0.3 0.3 0.3 1"/>
                  <geom name="finger_right" class="gripper_visual" pos="0 -0.022 0.2146"
                        size="0.012 0.014 0.045" rgba="0.3 0.3 0.3 1"/>
                  <!-- One capsule wraps the closed gripper for collision tests. -->
                  <geom name="gripper_collision" type="capsule" fromto="0 0 0.1346 0 0 0.2146"
                        size="0.05" group="3" rgba="0.9 0.2 0.2 0.3"/>
                  <!-- tool_frame: the TCP, 0.15 m beyond the flange along its z, same axes. -->
                  <site name="tool_frame" pos="0 0 0.2496" size="0.005" rgba="1 0 0 1"/>
                  <!-- ArUco plate (DICT_4X4_50 id 1, side 0.16 m) beside the gripper, on the
                       flange's -x side, its centre 0.10 m beyond the flange and 0.055 m off
                       the flange axis; plate plane parallel to the flange y-z plane. The site
                       "marker" has x = flange +y, y = flange +z and z toward the gripper
                       (flange +x): the printed face is its -z side, facing away from the
                       gripper (as in the Gen3 Lite cell). With the tool pointing down and the
                       flange y to the camera's right the marker appears upright. Visual only.
                       -->
                  <body name="aruco_plate" pos="0 0 0.1996">
                    <geom name="aruco_plate" type="box" pos="-0.055 0 0"
                          xyaxes="0 1 0 0 0 1" size="0.08 0.08 0.001"
                          contype="0" conaffinity="0" group="4" material="aruco"/>
                    <!-- White backing behind the plate: the quiet zone ArUco detection needs
                         around the marker's black border (2 cm each side). -->
                    <geom name="aruco_backing" type="box" pos="-0.0535 0 0"
                          xyaxes="0 1 0 0 0 1" size="0.1 0.1 0.0005"
                          contype="0" conaffinity="0" group="4" rgba="1 1 1 1"/>
                    <site name="marker" pos="-0.055 0 0" xyaxes="0 1 0 0 0 1"
                          size="0.005"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <contact>
    <!-- base_link has no joint, so MuJoCo welds it to the world and its parent/child filter
         does not apply to the shoulder: the shoulder housing always touches the base. -->
    <exclude body1="base_link" body2="shoulder_link"/>
    <!-- The shoulder-lift housing always touches the base (adjacent-but-one links). -->
    <exclude body1="base_link" body2="upper_arm_link"/>
  </contact>

</mujoco>
