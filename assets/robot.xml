<!-- A small soccer robot with a pivoted stereo head.

     Base: planar joints robot_x, robot_y (slides) and robot_yaw (hinge), so qpos is
     the pose [x, y, theta]. Head: a vertical pan hinge head_pan at (xc, 0,
     cam_height) in the robot frame, passing through the stereo centre. Cameras
     cam_left / cam_right at head y = +b/2 / -b/2 with parallel optical axes along
     the head's x (MuJoCo cameras look along their -z; xyaxes put image u to the
     right = -y and image v down = -z). Defaults: xc = 0.03 m, cam_height = 0.10 m,
     b = 0.03 m, fovy = 45 deg (sim.config.SceneConfig). -->
<mujoco model="stereo_robot">
  <asset>
    <material name="chassis" rgba="0.20 0.20 0.22 1" specular="0" shininess="0"/>
    <material name="wheel" rgba="0.05 0.05 0.05 1" specular="0" shininess="0"/>
    <material name="head" rgba="0.35 0.35 0.38 1" specular="0" shininess="0"/>
    <material name="lens" rgba="0.02 0.02 0.02 1" specular="0" shininess="0"/>
  </asset>

  <default>
    <default class="robot_visual">
      <geom contype="0" conaffinity="0" group="2" material="chassis"/>
    </default>
    <default class="robot_planar">
      <joint damping="0" armature="0.001" limited="false"/>
    </default>
  </default>

  <worldbody>
    <body name="robot" pos="0 0 0">
      <joint name="robot_x" class="robot_planar" type="slide" axis="1 0 0"/>
      <joint name="robot_y" class="robot_planar" type="slide" axis="0 1 0"/>
      <joint name="robot_yaw" class="robot_planar" type="hinge" axis="0 0 1"/>
      <!-- Chassis top at 6 cm: out of view even when the head looks backwards. -->
      <geom name="chassis" class="robot_visual" type="box" pos="0 0 0.032" size="0.035 0.035 0.028" mass="0.5"/>
      <geom name="wheel_left" class="robot_visual" type="cylinder" pos="0 0.038 0.02" euler="90 0 0" size="0.02 0.003" material="wheel" mass="0.02"/>
      <geom name="wheel_right" class="robot_visual" type="cylinder" pos="0 -0.038 0.02" euler="90 0 0" size="0.02 0.003" material="wheel" mass="0.02"/>
      <geom name="mast" class="robot_visual" type="cylinder" fromto="0.03 0 0.06 0.03 0 0.085" size="0.004" material="head" mass="0.01"/>
      <body name="head" pos="0.03 0 0.10">
        <joint name="head_pan" type="hinge" axis="0 0 1" range="-120 120" limited="true" armature="0.0001"/>
        <!-- The head housing sits behind the optical centres, so it never enters the view. -->
        <geom name="head_housing" class="robot_visual" type="box" pos="-0.022 0 0" size="0.014 0.028 0.012" material="head" mass="0.03"/>
        <camera name="cam_left" pos="0 0.015 0" xyaxes="0 -1 0 0 0 1" fovy="45"/>
        <camera name="cam_right" pos="0 -0.015 0" xyaxes="0 -1 0 0 0 1" fovy="45"/>
      </body>
    </body>
  </worldbody>
</mujoco>
