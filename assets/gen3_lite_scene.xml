<!--
  Kinova Gen3 Lite (6-DoF) with the closed 2-finger gripper, a table, the eye-to-hand
  RealSense D435 colour camera and the 20 cm ArUco plate, built from primitive geoms.

  Numbers: Kinova's public ROS description (gen3_lite_macro.xacro, gen3_lite_2f_macro.xacro)
  and the authors' scene; see docs/scene.md. Each body's pos/euler is the URDF joint origin
  in the parent link frame; every arm joint turns about its child link's local z.

  Geom groups: 0 arm and table (collision and visual), 1 gripper visual boxes,
  2 camera housing, 3 gripper collision capsule (not drawn by default), 4 ArUco plate.
  This file is the single source of truth for the robot: kinematics, collision capsules,
  the camera and the model points are all read from the compiled MjModel.
-->
<mujoco model="gen3_lite_eye_to_hand">
  <compiler angle="radian" eulerseq="XYZ" autolimits="true"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 0 1" damping="1" armature="0.01"/>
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
    <light name="key" pos="0.3 -0.6 1.5" dir="0 0.4 -1" diffuse="0.8 0.8 0.8"/>
    <!-- Table top at z = 0 (the robot base sits on it). -->
    <geom name="table" type="plane" size="1.5 1.5 0.01" material="table" group="0"/>

    <!-- Eye-to-hand camera: link at (0.3, -1.0, 0.2), rpy (0, 0, pi/2) in the base frame, so
         it looks along base +y. MuJoCo cameras look along their -z with +x right, +y up;
         relative to the Gazebo-style link that is xyaxes="0 -1 0 0 0 1", which in the base
         frame is xyaxes="1 0 0 0 0 1". Intrinsics: RealSense D435 colour at 640x480,
         fx 614.0474, fy 614.0447, cx 320.4499, cy 244.8173 (OpenCV convention: pixel
         centres at integer coordinates, y down). MuJoCo's renderer puts the principal
         point at (W/2 - 0.5 - px, H/2 - 0.5 - py) in that convention for principalpixel
         (px, py) (measured: tests/test_render.py), hence px = -0.9499, py = -5.3173. -->
    <camera name="realsense" pos="0.3 -1.0 0.2" xyaxes="1 0 0 0 0 1" resolution="640 480"
            focalpixel="614.0474 614.0447" principalpixel="-0.9499 -5.3173"
            sensorsize="0.00384 0.00288"/>
    <geom name="camera_housing" type="box" pos="0.3 -1.0135 0.2" size="0.045 0.0125 0.0125"
          contype="0" conaffinity="0" group="2" rgba="0.2 0.2 0.22 1"/>

    <body name="base_link" pos="0 0 0">
      <inertial pos="0 0 0.06" mass="1.146" diaginertia="0.003 0.003 0.002"/>
      <geom name="base_link" type="capsule" fromto="0 0 0.04 0 0 0.088" size="0.04"/>

      <body name="shoulder_link" pos="0 0 0.12825">
        <inertial pos="0 0 0.07" mass="0.96" diaginertia="0.002 0.002 0.001"/>
        <joint name="joint_1" range="-2.68 2.68"/>
        <geom name="shoulder_link" type="capsule" fromto="0 0 0.04 0 0 0.115" size="0.04"/>

        <body name="arm_link" pos="0 -0.03 0.115" euler="1.5708 0 0">
          <inertial pos="0 0.14 0.0285" mass="1.178" diaginertia="0.012 0.001 0.012"/>
          <joint name="joint_2" range="-2.61 2.61"/>
          <geom name="arm_link" type="capsule" fromto="0 0 0.0285 0 0.28 0.0285" size="0.04"/>

          <body name="forearm_link" pos="0 0.28 0" euler="-3.1416 0 0">
            <inertial pos="0 -0.07 0.021" mass="0.598" diaginertia="0.003 0.0005 0.003"/>
            <joint name="joint_3" range="-2.61 2.61"/>
            <geom name="forearm_link" type="capsule" fromto="0 0 0.021 0 -0.14 0.021"
                  size="0.036"/>

            <body name="lower_wrist_link" pos="0 -0.14 0.02" euler="1.5708 0 0">
              <inertial pos="0 0 0.06" mass="0.527" diaginertia="0.0012 0.0012 0.0004"/>
              <joint name="joint_4" range="-2.60 2.60"/>
              <geom name="lower_wrist_link" type="capsule" fromto="0 0 0.03 0 0 0.105"
                    size="0.033"/>

              <body name="upper_wrist_link" pos="0.0285 0 0.105" euler="0 1.5708 0">
                <inertial pos="-0.05 0 0.0285" mass="0.581" diaginertia="0.0004 0.001 0.001"/>
                <joint name="joint_5" range="-2.53 2.53"/>
                <geom name="upper_wrist_link" type="capsule" fromto="-0.03 0 0.0285 -0.105 0 0.0285"
                      size="0.03"/>

                <body name="end_effector_link" pos="-0.105 0 0.0285" euler="0 -1.5708 0">
                  <inertial pos="0 0 0.06" mass="0.14" diaginertia="0.0002 0.0002 0.0001"/>
                  <joint name="joint_6" range="-2.60 2.60"/>
                  <!-- gripper_base_link = dummy_link = end_effector_link (identity). -->
                  <geom name="gripper_base" class="gripper_visual" pos="0 0 0.039"
                        size="0.033 0.045 0.039"/>
                  <geom name="finger_left" class="gripper_visual" pos="0 0.022 0.118"
                        size="0.012 0.016 0.040" rgba="0.3 0.3 0.3 1"/>
                  <geom name="finger_right" class="gripper_visual" pos="0 -0.022 0.118"
                        size="0.012 0.016 0.040" rgba="0.3 0.3 0.3 1"/>
                  <!-- One capsule wraps the closed gripper for collision tests. -->
                  <geom name="gripper_collision" type="capsule" fromto="0 0 0.045 0 0 0.125"
                        size="0.04" group="3" rgba="0.9 0.2 0.2 0.3"/>
                  <!-- tool_frame: xyz (0, 0, 0.130), rpy (0, 0, pi/2). -->
                  <site name="tool_frame" pos="0 0 0.13" euler="0 0 1.5707963267948966"
                        size="0.005" rgba="1 0 0 1"/>
                  <!-- ArUco plate (DICT_4X4_50 id 1, side 0.20 m) on tool_frame at
                       xyz (0, -0.05, 0), rpy (-pi/2, 0, 0). Visual only. -->
                  <body name="aruco_plate" pos="0 0 0.13" euler="0 0 1.5707963267948966">
                    <geom name="aruco_plate" type="box" pos="0 -0.05 0" euler="-1.5707963267948966 0 0"
                          size="0.1 0.1 0.001" contype="0" conaffinity="0" group="4"
                          material="aruco"/>
                    <!-- White backing behind the plate: the quiet zone ArUco detection needs
                         around the marker's black border (2 cm each side). -->
                    <geom name="aruco_backing" type="box" pos="0 -0.0485 0"
                          euler="-1.5707963267948966 0 0" size="0.12 0.12 0.0005"
                          contype="0" conaffinity="0" group="4" rgba="1 1 1 1"/>
                    <site name="marker" pos="0 -0.05 0" euler="-1.5707963267948966 0 0"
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

</mujoco>
