# The thesis' PID map (§4.2, Fig. 4.14): the force-tracking error F_err,int (4.12) over the force
# PID's k_P x k_D, k_I for critical damping by model I (4.17), ΔW = 5 J, 3 s, on the unlimited
# actuator (the simulator's study mode: an ideal current source, no current, voltage, monitor or
# cable limit). The reference cell is the same run without the PID (feed-forward only).
name: pid_map
title: "F_err,int over k_P x k_D (k_I by 4.17), ΔW = 5 J, 3 s, unlimited actuator"
duration: 3.0
seeds: same  # every cell sees the same sensor noise: the map shows the gains, not the noise
base:
  sim.actuator: ideal_unlimited
  controller.delta_w: 5.0
  controller.pid.enabled: true
grid:
  controller.pid.k_p: {start: 0.1, stop: 1.9, step: 0.2}
  controller.pid.k_d: {start: 0.01, stop: 0.19, step: 0.02}
derived:
  controller.pid.k_i: k_i_critical_model1
reference:
  without PID: {controller.pid.enabled: false}
metrics: [f_err_int, hops, apex, clearance, i_peak, p_m_peak, p_m_mean, f_cable_peak, stalls]
plot:
  metric: f_err_int
  log: true
  labels: {controller.pid.k_p: "k_P [-]", controller.pid.k_d: "k_D [s]"}
