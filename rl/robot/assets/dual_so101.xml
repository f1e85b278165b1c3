<!--
  Two SO-101-like arms side by side at the near edge of a table (the LeHome dual-arm layout),
  both facing the workspace (+y). Primitive geoms only, so contacts are cheap.

  Per arm: shoulder_pan (z), shoulder_lift (x), elbow_flex (x), wrist_flex (x), wrist_roll
  (tool axis), and one gripper joint. The gripper is modelled as a parallel jaw: the actuated
  slide joint `*_gripper` drives one finger and a joint equality mirrors the other, so the
  12D joint vector holds exactly one gripper value per arm. Only finger pads, the table and task
  objects collide (contype/conaffinity 1); arm links are visual, which keeps contacts cheap.

  World frame: table surface at z = 0, x to the right as seen from the top camera, y away from
  the robots. The top camera looks straight down (MuJoCo cameras look along their -z).

  Integrator: Euler (joint damping integrated implicitly). With `implicitfast`, a gripper
  squeezing a small cube sometimes blew up within two substeps (cube speeds of 1e3-1e6 m/s,
  launched metres up or through the table, no NaN to flag it): about one lift grasp in eight
  ended that way, as spurious successes and failures. Euler and `implicit` replay the same
  grasps calmly; Euler is the cheaper of the two.
-->
<mujoco model="dual_so101">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.00208333333" integrator="Euler" cone="pyramidal"/>
  <default>
    <joint damping="0.6" armature="0.005"/>
    <geom contype="0" conaffinity="0" rgba="0.85 0.85 0.85 1" density="400"/>
    <default class="pad">
      <geom contype="1" conaffinity="1" friction="1.5 0.02 0.002" condim="4" solref="0.01 1" solimp="0.9 0.95 0.002" rgba="0.2 0.2 0.2 1" density="800"/>
    </default>
    <position kp="40" kv="0" forcerange="-4 4"/>
  </default>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <camera name="top" pos="0 0.05 1.1" xyaxes="1 0 0 0 1 0" fovy="55"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="0.5 0.4 0.02" contype="1" conaffinity="1" friction="1 0.01 0.001" rgba="0.55 0.45 0.35 1"/>

    <!-- LEFT ARM -->
    <body name="left_base" pos="-0.16 -0.32 0">
      <geom type="cylinder" size="0.04 0.045" pos="0 0 0.045" rgba="0.3 0.3 0.3 1"/>
      <body name="left_shoulder" pos="0 0 0.09" gravcomp="1">
        <joint name="left_shoulder_pan" axis="0 0 1" range="-1.9 1.9"/>
        <geom type="box" size="0.025 0.025 0.02" pos="0 0 0.01"/>
        <body name="left_upper_arm" pos="0 0 0.03" gravcomp="1">
          <joint name="left_shoulder_lift" axis="1 0 0" range="-1.75 1.75"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.11" size="0.016"/>
          <body name="left_forearm" pos="0 0 0.11" gravcomp="1">
            <joint name="left_elbow_flex" axis="1 0 0" range="-1.7 1.7"/>
            <geom type="capsule" fromto="0 0 0 0 0.13 0" size="0.014"/>
            <body name="left_wrist" pos="0 0.13 0" gravcomp="1">
              <joint name="left_wrist_flex" axis="1 0 0" range="-1.8 1.8"/>
              <geom type="capsule" fromto="0 0 0 0 0.03 0" size="0.012"/>
              <body name="left_gripper_base" pos="0 0.03 0" gravcomp="1">
                <joint name="left_wrist_roll" axis="0 1 0" range="-2.9 2.9"/>
                <geom type="box" size="0.03 0.012 0.012" pos="0 0.012 0" rgba="0.9 0.5 0.2 1"/>
                <site name="left_tool" pos="0 0.07 0" size="0.006" rgba="1 0 0 1"/>
                <body name="left_finger_a" pos="0.006 0.05 0" gravcomp="1">
                  <joint name="left_gripper" type="slide" axis="1 0 0" range="0 0.035" damping="2"/>
                  <geom class="pad" type="box" size="0.004 0.016 0.011" pos="0 0.008 0"/>
                </body>
                <body name="left_finger_b" pos="-0.006 0.05 0" gravcomp="1">
                  <joint name="left_gripper_mirror" type="slide" axis="-1 0 0" range="0 0.035" damping="2"/>
                  <geom class="pad" type="box" size="0.004 0.016 0.011" pos="0 0.008 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- RIGHT ARM: the mirror image of the left one about x = 0 (same joint conventions). -->
    <body name="right_base" pos="0.16 -0.32 0">
      <geom type="cylinder" size="0.04 0.045" pos="0 0 0.045" rgba="0.3 0.3 0.3 1"/>
      <body name="right_shoulder" pos="0 0 0.09" gravcomp="1">
        <joint name="right_shoulder_pan" axis="0 0 1" range="-1.9 1.9"/>
        <geom type="box" size="0.025 0.025 0.02" pos="0 0 0.01"/>
        <body name="right_upper_arm" pos="0 0 0.03" gravcomp="1">
          <joint name="right_shoulder_lift" axis="1 0 0" range="-1.75 1.75"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.11" size="0.016"/>
          <body name="right_forearm" pos="0 0 0.11" gravcomp="1">
            <joint name="right_elbow_flex" axis="1 0 0" range="-1.7 1.7"/>
            <geom type="capsule" fromto="0 0 0 0 0.13 0" size="0.014"/>
            <body name="right_wrist" pos="0 0.13 0" gravcomp="1">
              <joint name="right_wrist_flex" axis="1 0 0" range="-1.8 1.8"/>
              <geom type="capsule" fromto="0 0 0 0 0.03 0" size="0.012"/>
              <body name="right_gripper_base" pos="0 0.03 0" gravcomp="1">
                <joint name="right_wrist_roll" axis="0 1 0" range="-2.9 2.9"/>
                <geom type="box" size="0.03 0.012 0.012" pos="0 0.012 0" rgba="0.2 0.5 0.9 1"/>
                <site name="right_tool" pos="0 0.07 0" size="0.006" rgba="1 0 0 1"/>
                <body name="right_finger_a" pos="0.006 0.05 0" gravcomp="1">
                  <joint name="right_gripper" type="slide" axis="1 0 0" range="0 0.035" damping="2"/>
                  <geom class="pad" type="box" size="0.004 0.016 0.011" pos="0 0.008 0"/>
                </body>
                <body name="right_finger_b" pos="-0.006 0.05 0" gravcomp="1">
                  <joint name="right_gripper_mirror" type="slide" axis="-1 0 0" range="0 0.035" damping="2"/>
                  <geom class="pad" type="box" size="0.004 0.016 0.011" pos="0 0.008 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint joint1="left_gripper_mirror" joint2="left_gripper" polycoef="0 1 0 0 0" solref="0.005 1"/>
    <joint joint1="right_gripper_mirror" joint2="right_gripper" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="left_shoulder_pan" joint="left_shoulder_pan" ctrlrange="-1.9 1.9"/>
    <position name="left_shoulder_lift" joint="left_shoulder_lift" ctrlrange="-1.75 1.75"/>
    <position name="left_elbow_flex" joint="left_elbow_flex" ctrlrange="-1.7 1.7"/>
    <position name="left_wrist_flex" joint="left_wrist_flex" ctrlrange="-1.8 1.8" kp="20"/>
    <position name="left_wrist_roll" joint="left_wrist_roll" ctrlrange="-2.9 2.9" kp="10"/>
    <position name="left_gripper" joint="left_gripper" ctrlrange="0 0.035" kp="300" forcerange="-6 6"/>
    <position name="right_shoulder_pan" joint="right_shoulder_pan" ctrlrange="-1.9 1.9"/>
    <position name="right_shoulder_lift" joint="right_shoulder_lift" ctrlrange="-1.75 1.75"/>
    <position name="right_elbow_flex" joint="right_elbow_flex" ctrlrange="-1.7 1.7"/>
    <position name="right_wrist_flex" joint="right_wrist_flex" ctrlrange="-1.8 1.8" kp="20"/>
    <position name="right_wrist_roll" joint="right_wrist_roll" ctrlrange="-2.9 2.9" kp="10"/>
    <position name="right_gripper" joint="right_gripper" ctrlrange="0 0.035" kp="300" forcerange="-6 6"/>
  </actuator>
</mujoco>
