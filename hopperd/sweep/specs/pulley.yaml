# The pulley study the thesis proposed (§5.2.2) and never tested: knee pulley diameter d_p = 80 mm
# against 98 mm (drivetrain.r_p = d_p / 2) over the energy injected per stroke ΔW, on the rig's
# actuator (the ESCON on its 24 V / 10.5 A supply, every rig limit in force), 5 s per run.
# (The shipped configuration's r_p = 0.034 m is a 68 mm pulley.)
name: pulley
title: "pulley d_p 80 vs 98 mm over ΔW, the rig's 10.5 A actuator, 5 s"
duration: 5.0
grid:
  drivetrain.r_p: [0.040, 0.049]
  controller.delta_w: {start: 1.0, stop: 6.0, step: 1.0}
metrics: [clearance, clearance_max, apex, hop_frequency, hops, i_peak, p_m_peak, p_m_mean, f_cable_peak,
          knee_work_per_hop, energy_per_hop, stalls, f_err_int]
plot:
  kind: lines
  x: controller.delta_w
  hue: drivetrain.r_p
  metrics: [clearance, apex, hop_frequency, p_m_peak]
  labels: {controller.delta_w: "ΔW [J]", drivetrain.r_p: "r_p [m]"}
