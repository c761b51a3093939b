<!--
  One X500 on a ground plane. Keyframes: "ground" (standing on its landing gear) and "hover"
  (level at 2 m; hold it with the hover thrust 20.25 N up, applied through xfrc_applied).
-->
<mujoco model="x500_scene">
  <include file="quadrotor.xml"/>
  <option timestep="0.002" integrator="Euler" cone="pyramidal" jacobian="sparse">
    <flag energy="disable"/>
  </option>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.45 0.3" rgb2="0.3 0.4 0.25"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 0 50" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="50 50 1" material="grid" contype="1" conaffinity="1"/>
  </worldbody>
  <keyframe>
    <key name="ground" qpos="0 0 0.229 1 0 0 0"/>
    <key name="hover" qpos="0 0 2 1 0 0 0"/>
  </keyframe>
</mujoco>
