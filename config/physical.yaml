# Preset "physical": eq. (12) with the constants of a real small flexible-joint arm, no compensator.
#
# Source of the constants: the Quanser SRV02 rotary servo with the Rotary Flexible Joint module,
# nominal parameters as tabulated in "Nominal parameters of the FJR manipulator", Int. J. Smart
# Sensing and Intelligent Systems (2024), article ijssis-2024-0015:
#   J_eq = 0.0018 kg m^2 (motor side, referred to the output), J_arm = 0.0033 kg m^2,
#   B_eq = 0.015 N m s/rad, K_s = 1.3 N m/rad, K_g = 70, K_t = 0.00767 N m/A,
#   K_m = 0.0077 V s/rad, R_m = 2.6 Ohm, eta_m = 0.69, eta_g = 0.90.
# Mapping onto eq. (12) (our choices, stated):
#   J_M = J_eq; n = -1 (J_eq is already referred to the output; eq. (12) writes the coupling as
#     k (theta_L + theta_M / n), so n = -1 is the usual k (theta_L - theta_M));
#   B_M = B_eq + eta_g K_g^2 eta_m K_t K_m / R_m = 0.015 + 0.0691 = 0.0841: the SRV02 is driven by
#     voltage, so the back-EMF acts as motor damping;
#   m l^2 / 3 = J_arm with l = 0.30 m -> m = 0.11 kg; B_L = 0 (not given);
#   gravity g = 9.81: the module is mounted vertically (the Quanser module is horizontal; this
#     keeps eq. (12)'s sin(theta_L) nonlinearity).
# Torque limit: eta_g K_g eta_m K_t * 10 V / R_m = 1.28 N m at the 10 V amplifier limit; the
# controller's effort_limit enforces it (the command is the torque-equivalent of the voltage).
# The E-BAC gains were found with the batch mode (3,000 random sets, sampled loop at 1 kHz,
# r = 0.8, no overshoot, frozen-time poles stable at the start and at the end of the step):
# rise 0.14 s, 2 % settling 0.48 s, overshoot 0, |v| <= 0.8 N m. The best fixed pair found on the
# same loop settles in 0.50 s. The link-only feedback of the E-BAC (x3, x4) is non-collocated: on
# this joint fixed gains are stable only for K_p below about 1.3, so the gains here are small.
# Keys /**/<node>: each block applies to its node in any namespace (-r __ns:=/arm1).
/**/joint_sim:
  ros__parameters:
    period_s: 0.001
    clock_mode: lockstep
    substeps: 4
    initial_state: [0.0, 0.0, 0.0, 0.0]
    # The arm of a flexible-joint module does not turn 10 times in a step: a diverging loop.
    max_link_turns: 10.0
    plant:
      model: physical
      j_m_kgm2: 0.0018
      b_m_nms: 0.0841
      k_nm_rad: 1.3
      gear_ratio: -1.0
      m_kg: 0.11
      l_m: 0.30
      b_l_nms: 0.0
      g_m_s2: 9.81
    drive:
      enabled: false
/**/ebac_controller:
  ros__parameters:
    law: ebac
    alpha: 2.15
    beta: 6.25
    k_pf: 0.5
    k_vf: 0.0083
    kp_law: quadratic
    kv_law: exp
    effort_limit: 1.28
    reference_source: profile
    step_time_s: 0.0
    step_initial: 0.0
    step_final: 0.8
/**/dpm_monitor:
  ros__parameters:
    period_s: 0.01
    pole_model: realizable
    plant:
      model: physical
      j_m_kgm2: 0.0018
      b_m_nms: 0.0841
      k_nm_rad: 1.3
      gear_ratio: -1.0
      m_kg: 0.11
      l_m: 0.30
      b_l_nms: 0.0
      g_m_s2: 9.81
    drive:
      enabled: false
/**/mcap_recorder:
  ros__parameters:
    output_dir: bags
    prefix: ebac_physical
    compression: zstd
