<!--
  The physical preset's flexible joint (config/physical.yaml) for MuJoCo: eq. (12) of Song,
  Gupta and Homma with a Quanser SRV02 + Rotary Flexible Joint's constants.

  The rotor is a body on the hinge motor_joint (theta_M): its inertia J_M = 0.0018 kg m^2 about
  the axis and the viscous damping B_M = 0.0841 N m s/rad (with the back-EMF). The link is a
  child body on a second hinge, link_joint, about the same axis: its angle is the deflection
  theta_L - theta_M and its stiffness is the spring k = 1.3 N m/rad, so the spring torque is
  k (theta_L - theta_M) (eq. 12 with n = -1). The link is a uniform rod, m = 0.11 kg,
  l = 0.30 m, hanging down at theta_L = 0 (inertia m l^2 / 12 about its centre, m l^2 / 3 about
  the pivot), under gravity g = 9.81 m/s^2 across the horizontal axis: the torque
  -m g l / 2 sin(theta_L) of eq. (12). B_L = 0. The motor torque is applied to motor_joint.

  RK4 at 0.25 ms: four integration steps per 1 ms sample of the loop.
-->
<mujoco model="ebac_flexible_joint">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.00025" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="rotor" pos="0 0 0">
      <joint name="motor_joint" type="hinge" axis="0 1 0" damping="0.0841"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="0.0018 0.0018 0.0018"/>
      <geom type="cylinder" size="0.03 0.01" euler="1.5708 0 0" contype="0" conaffinity="0"/>
      <body name="link" pos="0 0 0">
        <joint name="link_joint" type="hinge" axis="0 1 0" stiffness="1.3" springref="0"/>
        <inertial pos="0 0 -0.15" mass="0.11" diaginertia="0.000825 0.000825 1e-9"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.005" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
