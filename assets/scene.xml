<!-- The soccer field, the stereo robot, lights and a fixed overhead camera.
     sim.scene.SoccerScene loads this file with mujoco.MjSpec.from_file and edits it
     from sim.config.SceneConfig (camera fovy and positions, head position, field
     size, landmarks, light level, off-screen buffer size). -->
<mujoco model="stereo_soccer">
  <include file="field.xml"/>
  <include file="robot.xml"/>

  <compiler angle="degree"/>
  <option timestep="0.01" gravity="0 0 -9.81"/>
  <!-- Fixed extent: znear = 0.005 * 2 m = 1 cm, zfar = 50 * 2 m. -->
  <statistic extent="2" center="0 0 0"/>

  <visual>
    <!-- Off-screen buffer: at least the camera resolution (SoccerScene sets it). -->
    <global offwidth="640" offheight="480"/>
    <!-- No shadows (about 40x the cost on a software renderer), no MSAA (exact
         segmentation masks and deterministic pixels). -->
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.005" zfar="50"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
  </visual>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir="0 0 -1" diffuse="0.5 0.5 0.5" specular="0 0 0" castshadow="false"/>
    <light name="fill" directional="true" pos="0 0 3" dir="0.3 0.2 -1" diffuse="0.2 0.2 0.2" specular="0 0 0" castshadow="false"/>
    <!-- Overhead camera for the overview picture: image x = world x, image up = world y. -->
    <camera name="top" pos="0 0 2.7" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>

  <keyframe>
    <key name="home" qpos="0 0 0 0"/>
  </keyframe>
</mujoco>
