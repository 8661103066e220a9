<!--
  VkHex, the 18-DoF hexapod of Qiu, Wei & Liu (Actuators 2023), Table 1.

  Frames: body x forward, y left, z up. Legs clockwise from the right front:
  RF (leg 1, phase reference), RM, RR, LR, LM, LF. Each leg: hip yaw (about body z),
  knee pitch, ankle pitch. Joint angles are zero with the whole leg stretched out
  horizontally along its mount direction; positive knee / ankle angles lift the
  link (hinge axis is -y of the leg frame). The foot site is the centre of the
  foot sphere, L3 from the ankle axis.

  Mass budget (10 kg total, Table 1): torso 8.26 kg (frame, battery, TX2, the six
  hip servos); per leg coxa 0.12 kg (link + knee servo, 72 g), femur 0.12 kg
  (link + ankle servo), tibia 0.045 kg + foot 0.005 kg. vkhex reads Table 3's
  "link mass 0.04-0.06 kg" as +/-0.01 kg about each link's nominal mass.

  Collisions (what collides with what, and why):
    * foot spheres <-> floor: the only leg contacts the physics resolves. Six
      sphere-plane contacts are the cheapest model MJX has of a point foot.
    * torso box <-> floor: physical, so a fallen robot lies on the floor; it also
      feeds the "link other than a foot touches the ground" termination.
    * coxa / femur / tibia capsules: contype = conaffinity = 0, no physical
      contacts. The env checks them geometrically (exact for capsules on a flat
      floor, and for capsule-capsule distance between neighbouring legs), which
      gives the paper's ground-contact and self-collision terminations without
      paying for 18 + 12 extra contact pairs in every MJX solver iteration.
      The terminations end the episode at first touch, so resolving those
      contacts physically would change nothing the agent sees.
    * feet, torso and floor use contype/conaffinity bits so that feet never
      collide with each other or with the torso (no need to solve those either).

  Solver (tuned for MJX, see docs/hierarchy.md and benchmarks/README.md,
  "Physics settings"): 2 ms step (5 substeps per 100 Hz policy tick, the SMC's
  500 Hz), Newton with 2 iterations and 6 line-search iterations (contacts here
  are few and stiff-ish: the solver converges in 2-3; 1 / 5 lets every gait
  fall), pyramidal cone (cheaper in MJX than elliptic, and the controller does
  not rely on exact Coulomb cones), semi-implicit Euler (the joint damping,
  0.02 N.m.s/rad on 0.005 kg.m2 armature, is far inside explicit stability at
  2 ms). Until the 2026-12-23 session this was Newton 4 / 8 with
  implicitfast: Euler + 2 / 6 walks the same (native MuJoCo fixed gaits within
  1.5 % in speed and 1.1 % in CoT, MJX against native 0.3 %, the SMC still beats
  PD under noise) and runs 1.47x the decisions per second on the 2-core CPU.
-->
<mujoco model="vkhex">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" iterations="2" ls_iterations="6" cone="pyramidal"
          integrator="Euler">
    <flag eulerdamp="disable"/>
  </option>

  <default>
    <default class="vkhex">
      <!-- Servo: 27.5 kg.cm stall = 2.697 N.m. The env's controller clips to the
           (possibly randomized) limit itself; ctrlrange is the hardware ceiling. -->
      <motor ctrlrange="-2.697 2.697" gear="1"/>
      <!-- Reflected rotor inertia of a hobby servo gearbox and its viscous loss. -->
      <joint type="hinge" armature="0.005" damping="0.02"/>
      <geom contype="0" conaffinity="0" density="0" rgba="0.25 0.27 0.3 1"/>
      <default class="hip">
        <joint axis="0 0 1" range="-60 60"/>
      </default>
      <default class="knee">
        <joint axis="0 -1 0" range="-90 120"/>
      </default>
      <default class="ankle">
        <joint axis="0 -1 0" range="-178 30"/>
      </default>
      <default class="coxa">
        <geom type="capsule" size="0.02" mass="0.12" rgba="0.7 0.7 0.72 1"/>
      </default>
      <default class="femur">
        <geom type="capsule" size="0.018" mass="0.12" rgba="0.7 0.7 0.72 1"/>
      </default>
      <default class="tibia">
        <!-- Stops 4 cm short of the foot centre so the foot sphere is the tip. -->
        <geom type="capsule" size="0.012" mass="0.045" rgba="0.2 0.45 0.8 1"/>
      </default>
      <default class="foot">
        <geom type="sphere" size="0.015" mass="0.005" contype="0" conaffinity="1"
              condim="3" friction="1.0 0.005 0.0001" rgba="0.1 0.1 0.1 1"/>
        <site type="sphere" size="0.005" rgba="1 0.3 0.1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="torso" pos="0 0 0.32" childclass="vkhex">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.1933 0.1116 0.04105" mass="8.26"
            contype="0" conaffinity="1" rgba="0.85 0.5 0.15 1"/>
      <site name="imu" pos="0 0 0" size="0.01"/>

      <body name="RF_coxa" pos="0.17 -0.1116 0" euler="0 0 -45">
        <joint name="RF_hip" class="hip"/>
        <geom name="RF_coxa" class="coxa" fromto="0 0 0 0.1179 0 0"/>
        <body name="RF_femur" pos="0.1179 0 0">
          <joint name="RF_knee" class="knee"/>
          <geom name="RF_femur" class="femur" fromto="0 0 0 0.1302 0 0"/>
          <body name="RF_tibia" pos="0.1302 0 0">
            <joint name="RF_ankle" class="ankle"/>
            <geom name="RF_tibia" class="tibia" fromto="0 0 0 0.3596 0 0"/>
            <geom name="RF_foot" class="foot" pos="0.3996 0 0"/>
            <site name="RF_foot" class="foot" pos="0.3996 0 0"/>
          </body>
        </body>
      </body>

      <body name="RM_coxa" pos="0 -0.1116 0" euler="0 0 -90">
        <joint name="RM_hip" class="hip"/>
        <geom name="RM_coxa" class="coxa" fromto="0 0 0 0.1179 0 0"/>
        <body name="RM_femur" pos="0.1179 0 0">
          <joint name="RM_knee" class="knee"/>
          <geom name="RM_femur" class="femur" fromto="0 0 0 0.1302 0 0"/>
          <body name="RM_tibia" pos="0.1302 0 0">
            <joint name="RM_ankle" class="ankle"/>
            <geom name="RM_tibia" class="tibia" fromto="0 0 0 0.3596 0 0"/>
            <geom name="RM_foot" class="foot" pos="0.3996 0 0"/>
            <site name="RM_foot" class="foot" pos="0.3996 0 0"/>
          </body>
        </body>
      </body>

      <body name="RR_coxa" pos="-0.17 -0.1116 0" euler="0 0 -135">
        <joint name="RR_hip" class="hip"/>
        <geom name="RR_coxa" class="coxa" fromto="0 0 0 0.1179 0 0"/>
        <body name="RR_femur" pos="0.1179 0 0">
          <joint name="RR_knee" class="knee"/>
          <geom name="RR_femur" class="femur" fromto="0 0 0 0.1302 0 0"/>
          <body name="RR_tibia" pos="0.1302 0 0">
            <joint name="RR_ankle" class="ankle"/>
            <geom name="RR_tibia" class="tibia" fromto="0 0 0 0.3596 0 0"/>
            <geom name="RR_foot" class="foot" pos="0.3996 0 0"/>
            <site name="RR_foot" class="foot" pos="0.3996 0 0"/>
          </body>
        </body>
      </body>

      <body name="LR_coxa" pos="-0.17 0.1116 0" euler="0 0 135">
        <joint name="LR_hip" class="hip"/>
        <geom name="LR_coxa" class="coxa" fromto="0 0 0 0.1179 0 0"/>
        <body name="LR_femur" pos="0.1179 0 0">
          <joint name="LR_knee" class="knee"/>
          <geom name="LR_femur" class="femur" fromto="0 0 0 0.1302 0 0"/>
          <body name="LR_tibia" pos="0.1302 0 0">
            <joint name="LR_ankle" class="ankle"/>
            <geom name="LR_tibia" class="tibia" fromto="0 0 0 0.3596 0 0"/>
            <geom name="LR_foot" class="foot" pos="0.3996 0 0"/>
            <site name="LR_foot" class="foot" pos="0.3996 0 0"/>
          </body>
        </body>
      </body>

      <body name="LM_coxa" pos="0 0.1116 0" euler="0 0 90">
        <joint name="LM_hip" class="hip"/>
        <geom name="LM_coxa" class="coxa" fromto="0 0 0 0.1179 0 0"/>
        <body name="LM_femur" pos="0.1179 0 0">
          <joint name="LM_knee" class="knee"/>
          <geom name="LM_femur" class="femur" fromto="0 0 0 0.1302 0 0"/>
          <body name="LM_tibia" pos="0.1302 0 0">
            <joint name="LM_ankle" class="ankle"/>
            <geom name="LM_tibia" class="tibia" fromto="0 0 0 0.3596 0 0"/>
            <geom name="LM_foot" class="foot" pos="0.3996 0 0"/>
            <site name="LM_foot" class="foot" pos="0.3996 0 0"/>
          </body>
        </body>
      </body>

      <body name="LF_coxa" pos="0.17 0.1116 0" euler="0 0 45">
        <joint name="LF_hip" class="hip"/>
        <geom name="LF_coxa" class="coxa" fromto="0 0 0 0.1179 0 0"/>
        <body name="LF_femur" pos="0.1179 0 0">
          <joint name="LF_knee" class="knee"/>
          <geom name="LF_femur" class="femur" fromto="0 0 0 0.1302 0 0"/>
          <body name="LF_tibia" pos="0.1302 0 0">
            <joint name="LF_ankle" class="ankle"/>
            <geom name="LF_tibia" class="tibia" fromto="0 0 0 0.3596 0 0"/>
            <geom name="LF_foot" class="foot" pos="0.3996 0 0"/>
            <site name="LF_foot" class="foot" pos="0.3996 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="RF_hip" joint="RF_hip" class="vkhex"/>
    <motor name="RF_knee" joint="RF_knee" class="vkhex"/>
    <motor name="RF_ankle" joint="RF_ankle" class="vkhex"/>
    <motor name="RM_hip" joint="RM_hip" class="vkhex"/>
    <motor name="RM_knee" joint="RM_knee" class="vkhex"/>
    <motor name="RM_ankle" joint="RM_ankle" class="vkhex"/>
    <motor name="RR_hip" joint="RR_hip" class="vkhex"/>
    <motor name="RR_knee" joint="RR_knee" class="vkhex"/>
    <motor name="RR_ankle" joint="RR_ankle" class="vkhex"/>
    <motor name="LR_hip" joint="LR_hip" class="vkhex"/>
    <motor name="LR_knee" joint="LR_knee" class="vkhex"/>
    <motor name="LR_ankle" joint="LR_ankle" class="vkhex"/>
    <motor name="LM_hip" joint="LM_hip" class="vkhex"/>
    <motor name="LM_knee" joint="LM_knee" class="vkhex"/>
    <motor name="LM_ankle" joint="LM_ankle" class="vkhex"/>
    <motor name="LF_hip" joint="LF_hip" class="vkhex"/>
    <motor name="LF_knee" joint="LF_knee" class="vkhex"/>
    <motor name="LF_ankle" joint="LF_ankle" class="vkhex"/>
  </actuator>

  <sensor>
    <gyro name="gyro" site="imu"/>
    <velocimeter name="local_linvel" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <framequat name="orientation" objtype="site" objname="imu"/>
    <framepos name="imu_pos" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
