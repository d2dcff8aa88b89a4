# Preset "paper": the case study of Song, Gupta and Homma, Section 4, as fixed by
# docs/model.md. Plant in the (17) form (a4 = -1), compensator
# G_c = 10 Nz F12 / F12s in the drive behind a (tau_c s + 1)^2 filter, E-BAC gains of
# Section 4.2. These equal the nodes' embedded defaults; the file states them explicitly.
# The monitor's model block repeats the joint's (no YAML anchors: rcl's parser has none).
# Keys /**/<node>: each block applies to its node in any namespace (-r __ns:=/arm1).
# Load with: ros2 run ebac_ros <node> --ros-args --params-file config/paper.yaml
/**/joint_sim:
  ros__parameters:
    period_s: 0.001
    clock_mode: lockstep
    substeps: 1
    initial_state: [0.0, 0.0, 0.0, 0.0]
    # A link past 10 turns is a diverging loop (the case study's step moves it 0.014 rad):
    # the run stops with an ERROR instead of publishing the divergence as data.
    max_link_turns: 10.0
    plant:
      model: coefficients
      a1: 1.0
      a2: 1.0
      a3: 1.0
      a4: -1.0
      a5: 1.0
      a6: 1.0
      a7: 1.0
      b: 1.0
    drive:
      enabled: true
      # zeros: Nz = s^2 + 204 s + 10405.3924 (-102 +/- j1.18) and the cancelled plant pair F12
      zeros_re: [-102.0, -102.0, -0.867893, -0.867893]
      zeros_im: [1.18, -1.18, 1.177007, -1.177007]
      # poles: F12 moved by -100 (F12s)
      poles_re: [-100.867893, -100.867893]
      poles_im: [1.177007, -1.177007]
      gain: 10.0
      filter_tau_s: 1.0e-5
/**/ebac_controller:
  ros__parameters:
    law: ebac
    alpha: 2.0
    beta: 1.0
    k_pf: 70.0
    k_vf: 5.5
    kp_law: quadratic
    kv_law: exp
    # The case study's unit step commands at most |v| = 1 (v = r at t = 0, then less): 10 x
    # that leaves its numbers untouched and keeps a diverging loop's command finite and bounded.
    effort_limit: 10.0
    reference_source: profile
    step_time_s: 0.0
    step_initial: 0.0
    step_final: 1.0
/**/dpm_monitor:
  ros__parameters:
    period_s: 0.01
    pole_model: realizable
    plant:
      model: coefficients
      a1: 1.0
      a2: 1.0
      a3: 1.0
      a4: -1.0
      a5: 1.0
      a6: 1.0
      a7: 1.0
      b: 1.0
    drive:
      enabled: true
      # zeros: Nz = s^2 + 204 s + 10405.3924 (-102 +/- j1.18) and the cancelled plant pair F12
      zeros_re: [-102.0, -102.0, -0.867893, -0.867893]
      zeros_im: [1.18, -1.18, 1.177007, -1.177007]
      # poles: F12 moved by -100 (F12s)
      poles_re: [-100.867893, -100.867893]
      poles_im: [1.177007, -1.177007]
      gain: 10.0
      filter_tau_s: 1.0e-5
/**/mcap_recorder:
  ros__parameters:
    output_dir: bags
    prefix: ebac_paper
    compression: zstd
