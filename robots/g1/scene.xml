<!-- Flat-floor scene for the G1. Floor contacts are explicit pairs (see g1.xml). -->
<mujoco model="g1_scene">
  <include file="g1.xml"/>

  <option timestep="0.002" iterations="4" ls_iterations="8" integrator="implicitfast">
    <flag eulerdamp="disable"/>
  </option>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="140" elevation="-20" offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <texture type="2d" name="groundplane" builtin="checker" mark="edge" rgb1="0.2 0.3 0.4"
      rgb2="0.1 0.2 0.3" markrgb="0.8 0.8 0.8" width="300" height="300"/>
    <material name="groundplane" texture="groundplane" texuniform="true" texrepeat="5 5" reflectance="0.2"/>
  </asset>

  <worldbody>
    <light pos="0 0 3.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="groundplane" contype="0" conaffinity="0"/>
  </worldbody>

  <contact>
    <!-- floor against every part that walking, falling and getting up puts on the floor -->
    <pair name="floor_left_foot_in" geom1="floor" geom2="left_foot_in_col" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="floor_left_foot_out" geom1="floor" geom2="left_foot_out_col" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="floor_right_foot_in" geom1="floor" geom2="right_foot_in_col" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="floor_right_foot_out" geom1="floor" geom2="right_foot_out_col" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="floor_left_shin" geom1="floor" geom2="left_shin_col"/>
    <pair name="floor_right_shin" geom1="floor" geom2="right_shin_col"/>
    <pair name="floor_left_knee" geom1="floor" geom2="left_knee_col"/>
    <pair name="floor_right_knee" geom1="floor" geom2="right_knee_col"/>
    <pair name="floor_left_thigh" geom1="floor" geom2="left_thigh_col"/>
    <pair name="floor_right_thigh" geom1="floor" geom2="right_thigh_col"/>
    <pair name="floor_pelvis" geom1="floor" geom2="pelvis_col"/>
    <pair name="floor_torso" geom1="floor" geom2="torso_col"/>
    <pair name="floor_head" geom1="floor" geom2="head_col"/>
    <pair name="floor_left_elbow" geom1="floor" geom2="left_elbow_col"/>
    <pair name="floor_right_elbow" geom1="floor" geom2="right_elbow_col"/>
    <pair name="floor_left_hand" geom1="floor" geom2="left_hand_col"/>
    <pair name="floor_right_hand" geom1="floor" geom2="right_hand_col"/>
  </contact>
</mujoco>
