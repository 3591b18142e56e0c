<!-- The "robocup" world: scene.xml (field, robot, lights, cameras) plus robocup.xml.
     sim.scene.SoccerScene loads this file instead of scene.xml for
     SceneConfig(world="robocup"); scene.xml itself stays the "plain" world. -->
<mujoco model="stereo_soccer_robocup">
  <include file="scene.xml"/>
  <include file="robocup.xml"/>
</mujoco>
