<!-- A small-league robot-soccer field (2.2 m x 1.8 m, FIRA MiroSot-like) with four
     globally distinct landmarks: saturated spheres on thin grey poles outside the
     goal lines. The sphere centre is each landmark's feature point.

     Frames: origin at the field centre, x along the length, y across, z up.
     sim.scene.SoccerScene rescales these geoms and rebuilds the landmark bodies
     from sim.config.SceneConfig through mujoco.MjSpec; the values below are the
     defaults of that config. -->
<mujoco model="soccer_field">
  <asset>
    <!-- No specular: highlights would wash the landmark hues out. -->
    <material name="carpet" rgba="0.13 0.45 0.16 1" specular="0" shininess="0" reflectance="0"/>
    <material name="surround" rgba="0.30 0.30 0.30 1" specular="0" shininess="0" reflectance="0"/>
    <material name="line" rgba="0.92 0.92 0.92 1" specular="0" shininess="0" reflectance="0"/>
    <material name="goal" rgba="0.95 0.95 0.95 1" specular="0" shininess="0" reflectance="0"/>
    <material name="goal_net" rgba="0.70 0.70 0.70 1" specular="0" shininess="0" reflectance="0"/>
    <material name="pole" rgba="0.55 0.55 0.55 1" specular="0" shininess="0" reflectance="0"/>
    <material name="landmark_red" rgba="0.9 0.05 0.05 1" specular="0" shininess="0" emission="0.2"/>
    <material name="landmark_yellow" rgba="0.9 0.85 0.05 1" specular="0" shininess="0" emission="0.2"/>
    <material name="landmark_blue" rgba="0.05 0.15 0.9 1" specular="0" shininess="0" emission="0.2"/>
    <material name="landmark_magenta" rgba="0.85 0.05 0.85 1" specular="0" shininess="0" emission="0.2"/>
  </asset>

  <default>
    <default class="field_visual">
      <geom type="box" contype="0" conaffinity="0" group="1" material="line"/>
      <default class="field_line">
        <geom type="box" material="line"/>
      </default>
      <default class="goal_bar">
        <geom type="cylinder" size="0.008" material="goal"/>
      </default>
      <default class="landmark_sphere">
        <geom type="sphere" size="0.025"/>
      </default>
      <default class="landmark_pole">
        <geom type="cylinder" size="0.004" material="pole"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- The surround, then the carpet and 2 cm lines a hair above it (no z-fighting). -->
    <geom name="surround" class="field_visual" type="plane" size="2.0 1.7 0.05" material="surround"/>
    <geom name="carpet" class="field_visual" pos="0 0 0.0005" size="1.25 1.05 0.0005" material="carpet"/>
    <geom name="line_side_pos_y" class="field_line" pos="0 0.89 0.0015" size="1.1 0.01 0.0005"/>
    <geom name="line_side_neg_y" class="field_line" pos="0 -0.89 0.0015" size="1.1 0.01 0.0005"/>
    <geom name="line_goal_neg_x" class="field_line" pos="-1.09 0 0.0015" size="0.01 0.9 0.0005"/>
    <geom name="line_goal_pos_x" class="field_line" pos="1.09 0 0.0015" size="0.01 0.9 0.0005"/>
    <geom name="line_centre" class="field_line" pos="0 0 0.0015" size="0.01 0.9 0.0005"/>
    <!-- Centre circle: a white disc under a green one. -->
    <geom name="centre_circle" class="field_line" type="cylinder" pos="0 0 0.0012" size="0.25 0.0002"/>
    <geom name="centre_circle_inner" class="field_line" type="cylinder" pos="0 0 0.0014" size="0.23 0.0002" material="carpet"/>

    <!-- Goals: 0.4 m wide, 0.15 m deep, 0.08 m high (below the camera height, so
         they can never occlude a landmark seen from the robot's head). -->
    <body name="goal_neg_x" pos="-1.1 0 0">
      <geom name="goal_neg_x_post_pos_y" class="goal_bar" fromto="0 0.2 0 0 0.2 0.08"/>
      <geom name="goal_neg_x_post_neg_y" class="goal_bar" fromto="0 -0.2 0 0 -0.2 0.08"/>
      <geom name="goal_neg_x_crossbar" class="goal_bar" fromto="0 -0.2 0.08 0 0.2 0.08"/>
      <geom name="goal_neg_x_back" class="field_visual" pos="-0.15 0 0.04" size="0.002 0.2 0.04" material="goal_net"/>
      <geom name="goal_neg_x_wall_pos_y" class="field_visual" pos="-0.075 0.2 0.04" size="0.075 0.002 0.04" material="goal_net"/>
      <geom name="goal_neg_x_wall_neg_y" class="field_visual" pos="-0.075 -0.2 0.04" size="0.075 0.002 0.04" material="goal_net"/>
    </body>
    <body name="goal_pos_x" pos="1.1 0 0">
      <geom name="goal_pos_x_post_pos_y" class="goal_bar" fromto="0 0.2 0 0 0.2 0.08"/>
      <geom name="goal_pos_x_post_neg_y" class="goal_bar" fromto="0 -0.2 0 0 -0.2 0.08"/>
      <geom name="goal_pos_x_crossbar" class="goal_bar" fromto="0 -0.2 0.08 0 0.2 0.08"/>
      <geom name="goal_pos_x_back" class="field_visual" pos="0.15 0 0.04" size="0.002 0.2 0.04" material="goal_net"/>
      <geom name="goal_pos_x_wall_pos_y" class="field_visual" pos="0.075 0.2 0.04" size="0.075 0.002 0.04" material="goal_net"/>
      <geom name="goal_pos_x_wall_neg_y" class="field_visual" pos="0.075 -0.2 0.04" size="0.075 0.002 0.04" material="goal_net"/>
    </body>

    <!-- Landmarks (sim.config.default_landmarks): body at the sphere centre, the
         pole reaching from the ground into the sphere (hidden inside it). -->
    <body name="landmark_red" pos="-1.15 0.55 0.15">
      <geom name="landmark_red_sphere" class="landmark_sphere" material="landmark_red"/>
      <geom name="landmark_red_pole" class="landmark_pole" fromto="0 0 -0.15 0 0 0"/>
    </body>
    <body name="landmark_yellow" pos="-1.15 -0.55 0.15">
      <geom name="landmark_yellow_sphere" class="landmark_sphere" material="landmark_yellow"/>
      <geom name="landmark_yellow_pole" class="landmark_pole" fromto="0 0 -0.15 0 0 0"/>
    </body>
    <body name="landmark_blue" pos="1.15 0.55 0.15">
      <geom name="landmark_blue_sphere" class="landmark_sphere" material="landmark_blue"/>
      <geom name="landmark_blue_pole" class="landmark_pole" fromto="0 0 -0.15 0 0 0"/>
    </body>
    <body name="landmark_magenta" pos="1.15 -0.55 0.15">
      <geom name="landmark_magenta_sphere" class="landmark_sphere" material="landmark_magenta"/>
      <geom name="landmark_magenta_pole" class="landmark_pole" fromto="0 0 -0.15 0 0 0"/>
    </body>
  </worldbody>
</mujoco>
