<!-- The "robocup" world's additions to scene.xml (robocup_scene.xml includes both): a
     textured carpet, penalty areas, goals in yellow (-x) and blue (+x), hall walls with
     posters and clutter, an orange ball and up to four other robots with red/blue team
     markers. sim.scene.SoccerScene swaps the carpet's and goals' materials, places the
     walls and penalty lines for the field size and deletes the robots beyond
     SceneConfig.n_robots (all through mujoco.MjSpec); the values below are those of the
     default 2.2 m x 1.8 m field.

     Kept hard but solvable for the landmark detector (spheres of r = 2.5 cm at 0.15 m):
     every distractor of a landmark hue differs in geometry. The posters in red, yellow
     and blue hang 0.6 m and higher (no landmark is seen against them from the field but
     from close up); the blue crate, the red extinguisher and the goals are no discs; the
     ball is orange and lies on the floor; the robots stay below 0.12 m, so they occlude
     a landmark only in part or from close up. The ball and robots are mocap bodies
     (SoccerScene.render_stereo(robots=, ball=) moves them; no qpos, so the keyframe is
     scene.xml's). No shadows, few geoms and small procedural textures: the software
     renderer pays per geom and per textured pixel. -->
<mujoco model="robocup_world">
  <asset>
    <!-- Procedural textures (deterministic: MuJoCo seeds its own generator), small and
         few: textured pixels dominate the robocup world's extra render cost. -->
    <texture name="carpet_fibres" type="2d" builtin="flat" width="32" height="32"
             rgb1="0.12 0.43 0.15" mark="random" random="0.25" markrgb="0.17 0.52 0.20"/>
    <texture name="banner_checks" type="2d" builtin="checker" width="32" height="32"
             rgb1="0.95 0.95 0.95" rgb2="0.10 0.10 0.12"/>
    <!-- texuniform: texrepeat counts repetitions per metre, the same on every geom. -->
    <material name="carpet_textured" texture="carpet_fibres" texrepeat="6 6" texuniform="true"
              specular="0" shininess="0" reflectance="0"/>
    <!-- Plain walls: on the software renderer a textured pixel costs about twice an
         untextured one, and the walls fill the upper half of most views. -->
    <material name="wall" rgba="0.58 0.56 0.52 1" specular="0" shininess="0" reflectance="0"/>
    <material name="skirting" rgba="0.30 0.28 0.26 1" specular="0" shininess="0" reflectance="0"/>
    <material name="goal_yellow" rgba="0.92 0.80 0.08 1" specular="0" shininess="0" reflectance="0"/>
    <material name="goal_blue" rgba="0.10 0.22 0.85 1" specular="0" shininess="0" reflectance="0"/>
    <material name="ball" rgba="1.0 0.42 0.02 1" specular="0" shininess="0" reflectance="0"/>
    <material name="team_red" rgba="0.88 0.08 0.06 1" specular="0" shininess="0" reflectance="0"/>
    <material name="team_blue" rgba="0.08 0.20 0.88 1" specular="0" shininess="0" reflectance="0"/>
    <material name="bot_chassis" rgba="0.18 0.18 0.20 1" specular="0" shininess="0" reflectance="0"/>
    <material name="bot_head" rgba="0.40 0.40 0.42 1" specular="0" shininess="0" reflectance="0"/>
    <material name="poster_red" rgba="0.85 0.10 0.10 1" specular="0" shininess="0" reflectance="0"/>
    <material name="poster_yellow" rgba="0.90 0.82 0.12 1" specular="0" shininess="0" reflectance="0"/>
    <material name="poster_blue" rgba="0.12 0.25 0.80 1" specular="0" shininess="0" reflectance="0"/>
    <material name="poster_cyan" rgba="0.10 0.65 0.70 1" specular="0" shininess="0" reflectance="0"/>
    <material name="poster_white" rgba="0.92 0.92 0.90 1" specular="0" shininess="0" reflectance="0"/>
    <material name="banner" texture="banner_checks" texrepeat="5 5" texuniform="true"
              specular="0" shininess="0" reflectance="0"/>
    <material name="cardboard" rgba="0.55 0.40 0.24 1" specular="0" shininess="0" reflectance="0"/>
    <material name="crate_blue" rgba="0.10 0.20 0.70 1" specular="0" shininess="0" reflectance="0"/>
    <material name="extinguisher" rgba="0.80 0.06 0.05 1" specular="0" shininess="0" reflectance="0"/>
  </asset>

  <default>
    <default class="robocup_visual">
      <geom type="box" contype="0" conaffinity="0" group="1"/>
      <default class="penalty_line">
        <geom material="line"/>
      </default>
      <default class="wall">
        <geom material="wall"/>
      </default>
      <!-- Posters: 6 mm boards on the wall's inner face (local +x points into the hall). -->
      <default class="poster">
        <geom material="poster_white"/>
      </default>
      <default class="bot">
        <geom material="bot_chassis"/>
        <default class="team_marker">
          <geom type="cylinder"/>
        </default>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- Penalty areas, 0.25 m deep and 0.8 m wide, drawn like the field lines. -->
    <geom name="penalty_neg_x_front" class="penalty_line" pos="-0.86 0 0.0015" size="0.01 0.4 0.0005"/>
    <geom name="penalty_neg_x_side_pos_y" class="penalty_line" pos="-0.975 0.39 0.0015" size="0.105 0.01 0.0005"/>
    <geom name="penalty_neg_x_side_neg_y" class="penalty_line" pos="-0.975 -0.39 0.0015" size="0.105 0.01 0.0005"/>
    <geom name="penalty_pos_x_front" class="penalty_line" pos="0.86 0 0.0015" size="0.01 0.4 0.0005"/>
    <geom name="penalty_pos_x_side_pos_y" class="penalty_line" pos="0.975 0.39 0.0015" size="0.105 0.01 0.0005"/>
    <geom name="penalty_pos_x_side_neg_y" class="penalty_line" pos="0.975 -0.39 0.0015" size="0.105 0.01 0.0005"/>

    <!-- Hall walls, 2 m high, at the surround's edge; each body's x axis points inwards,
         its y axis along the wall. -->
    <body name="wall_neg_x" pos="-2.0 0 0">
      <geom name="wall_neg_x" class="wall" pos="-0.02 0 1.0" size="0.02 1.74 1.0"/>
      <geom name="wall_neg_x_skirting" class="wall" pos="0.005 0 0.06" size="0.005 1.74 0.06" material="skirting"/>
      <geom name="wall_neg_x_poster_red" class="poster" pos="0.003 0.9 0.85" size="0.003 0.3 0.22" material="poster_red"/>
      <geom name="wall_neg_x_banner" class="poster" pos="0.003 -0.5 1.1" size="0.003 0.7 0.15" material="banner"/>
      <geom name="wall_neg_x_box" class="robocup_visual" pos="0.2 -1.2 0.15" size="0.2 0.25 0.15" material="cardboard"/>
    </body>
    <body name="wall_pos_x" pos="2.0 0 0" euler="0 0 180">
      <geom name="wall_pos_x" class="wall" pos="-0.02 0 1.0" size="0.02 1.74 1.0"/>
      <geom name="wall_pos_x_skirting" class="wall" pos="0.005 0 0.06" size="0.005 1.74 0.06" material="skirting"/>
      <geom name="wall_pos_x_poster_yellow" class="poster" pos="0.003 0.6 0.9" size="0.003 0.25 0.3" material="poster_yellow"/>
      <geom name="wall_pos_x_poster_white" class="poster" pos="0.003 -0.4 0.75" size="0.003 0.35 0.25"/>
      <geom name="wall_pos_x_crate" class="robocup_visual" pos="0.25 -1.3 0.2" size="0.2 0.2 0.2" material="crate_blue"/>
    </body>
    <body name="wall_pos_y" pos="0 1.7 0" euler="0 0 -90">
      <geom name="wall_pos_y" class="wall" pos="-0.02 0 1.0" size="0.02 2.04 1.0"/>
      <geom name="wall_pos_y_skirting" class="wall" pos="0.005 0 0.06" size="0.005 2.04 0.06" material="skirting"/>
      <geom name="wall_pos_y_poster_blue" class="poster" pos="0.003 -0.8 1.0" size="0.003 0.4 0.25" material="poster_blue"/>
      <geom name="wall_pos_y_poster_cyan" class="poster" pos="0.003 0.9 0.7" size="0.003 0.3 0.2" material="poster_cyan"/>
      <geom name="wall_pos_y_extinguisher" class="robocup_visual" type="cylinder" pos="0.1 1.6 0.2" size="0.06 0.2" material="extinguisher"/>
    </body>
    <body name="wall_neg_y" pos="0 -1.7 0" euler="0 0 90">
      <geom name="wall_neg_y" class="wall" pos="-0.02 0 1.0" size="0.02 2.04 1.0"/>
      <geom name="wall_neg_y_skirting" class="wall" pos="0.005 0 0.06" size="0.005 2.04 0.06" material="skirting"/>
      <geom name="wall_neg_y_banner" class="poster" pos="0.003 0.3 1.2" size="0.003 0.9 0.12" material="banner"/>
      <geom name="wall_neg_y_poster_white" class="poster" pos="0.003 -1.1 0.8" size="0.003 0.3 0.3"/>
      <geom name="wall_neg_y_boxes" class="robocup_visual" pos="0.2 1.4 0.1" size="0.15 0.3 0.1" material="cardboard"/>
    </body>

    <!-- The ball (r = 2.1 cm, a golf ball as in the small leagues), near the red landmark. -->
    <body name="ball" mocap="true" pos="-0.8 0.4 0">
      <geom name="ball" class="robocup_visual" type="sphere" pos="0 0 0.021" size="0.021" material="ball"/>
    </body>

    <!-- Other robots, 0.12 m tall: chassis, a team band round it, a head and a team disc on
         top. Frame: x forward, origin on the ground; teams alternate red, blue. -->
    <body name="bot_0" mocap="true" pos="0.45 0.35 0" euler="0 0 180">
      <geom name="bot_0_chassis" class="bot" pos="0 0 0.032" size="0.035 0.035 0.028"/>
      <geom name="bot_0_band" class="bot" pos="0 0 0.048" size="0.0355 0.0355 0.008" material="team_red"/>
      <geom name="bot_0_head" class="bot" pos="0 0 0.0975" size="0.02 0.03 0.0175" material="bot_head"/>
      <geom name="bot_0_marker" class="team_marker" pos="0 0 0.1175" size="0.02 0.0025" material="team_red"/>
    </body>
    <body name="bot_1" mocap="true" pos="0.55 -0.45 0" euler="0 0 150">
      <geom name="bot_1_chassis" class="bot" pos="0 0 0.032" size="0.035 0.035 0.028"/>
      <geom name="bot_1_band" class="bot" pos="0 0 0.048" size="0.0355 0.0355 0.008" material="team_blue"/>
      <geom name="bot_1_head" class="bot" pos="0 0 0.0975" size="0.02 0.03 0.0175" material="bot_head"/>
      <geom name="bot_1_marker" class="team_marker" pos="0 0 0.1175" size="0.02 0.0025" material="team_blue"/>
    </body>
    <body name="bot_2" mocap="true" pos="-0.5 -0.1 0" euler="0 0 0">
      <geom name="bot_2_chassis" class="bot" pos="0 0 0.032" size="0.035 0.035 0.028"/>
      <geom name="bot_2_band" class="bot" pos="0 0 0.048" size="0.0355 0.0355 0.008" material="team_red"/>
      <geom name="bot_2_head" class="bot" pos="0 0 0.0975" size="0.02 0.03 0.0175" material="bot_head"/>
      <geom name="bot_2_marker" class="team_marker" pos="0 0 0.1175" size="0.02 0.0025" material="team_red"/>
    </body>
    <body name="bot_3" mocap="true" pos="-0.35 0.5 0" euler="0 0 -30">
      <geom name="bot_3_chassis" class="bot" pos="0 0 0.032" size="0.035 0.035 0.028"/>
      <geom name="bot_3_band" class="bot" pos="0 0 0.048" size="0.0355 0.0355 0.008" material="team_blue"/>
      <geom name="bot_3_head" class="bot" pos="0 0 0.0975" size="0.02 0.03 0.0175" material="bot_head"/>
      <geom name="bot_3_marker" class="team_marker" pos="0 0 0.1175" size="0.02 0.0025" material="team_blue"/>
    </body>
  </worldbody>
</mujoco>
